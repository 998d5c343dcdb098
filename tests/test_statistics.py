"""The paired t test every claim carries: known values, scipy's ttest_rel, the degenerate cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import ttest_rel

from gp2.evaluation.statistics import paired_difference


def test_a_known_paired_difference():
    # differences -0.03, -0.04, -0.02: mean -0.03, sample sd 0.01, se 0.01 / sqrt 3
    test = paired_difference([0.10, 0.11, 0.12], [0.13, 0.15, 0.14])
    assert test["mean"] == pytest.approx(-0.03) and test["se"] == pytest.approx(0.01 / 3**0.5)
    assert test["t"] == pytest.approx(-3 * 3**0.5) and test["df"] == 2 and test["n"] == 3
    assert test["p"] == pytest.approx(0.035098718645984565, rel=1e-9) and test["significant"]


@pytest.mark.parametrize("n", [3, 10, 200])
def test_it_agrees_with_scipy_ttest_rel(n):
    rng = np.random.default_rng(n)
    first, second = rng.normal(size=n), rng.normal(0.3, 1.0, size=n)
    test, reference = paired_difference(first, second), ttest_rel(first, second)
    assert test["t"] == pytest.approx(reference.statistic, rel=1e-12)
    assert test["p"] == pytest.approx(reference.pvalue, rel=1e-9)
    assert test["significant"] == (reference.pvalue < 0.05)


def test_the_order_flips_the_sign_not_the_p_value():
    a, b = [0.2, 0.5, 0.1, 0.4], [0.1, 0.45, 0.15, 0.2]
    ab, ba = paired_difference(a, b), paired_difference(b, a)
    assert ab["t"] == -ba["t"] and ab["p"] == ba["p"]


def test_no_spread_or_one_pair_gives_no_statistic():
    same = paired_difference([0.1, 0.2, 0.3], [0.1, 0.2, 0.3])
    assert same["mean"] == 0.0 and math.isnan(same["t"]) and not same["significant"]
    one = paired_difference([0.1], [0.2])
    assert one["df"] == 0 and math.isnan(one["p"]) and not one["significant"]
