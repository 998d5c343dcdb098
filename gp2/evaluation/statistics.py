"""Paired comparisons (docs/design.md §9): the statistic every claim of docs/results.md carries.

Two methods scored on the same scenes, or trained from the same seeds (a training seed fixes
the initialisation and the sampling, so cells of one seed share them), differ by a per-item
difference whose mean is tested against zero: the paired t test, ``t = mean / (std / sqrt n)``
with ``n - 1`` degrees of freedom. With three seeds (df = 2) a difference needs ``|t| > 4.30``
for p < 0.05; that is the honest price of three seeds.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.stats import t as student_t


def paired_difference(first: list[float], second: list[float]) -> dict[str, Any]:
    """Paired comparison of ``first - second`` (same scenes, or same seeds): the mean
    difference, its standard error, the paired t statistic with ``df = n - 1`` and its
    two-sided p; ``significant`` when p < 0.05."""
    diff = np.asarray(first, np.float64) - np.asarray(second, np.float64)
    n, mean = len(diff), float(diff.mean())
    se = float(diff.std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan
    if n > 1 and se > 0:
        t = mean / se
        p = float(2 * student_t.sf(abs(t), n - 1))
    else:
        t, p = math.nan, math.nan
    return {"mean": mean, "se": se, "n": n, "df": n - 1, "t": t, "p": p,
            "significant": bool(p < 0.05)}  # fmt: skip
