"""The shift cost measures a disparity shift and nothing else, on the demo's indoor rooms: not
a scale, not a compressed depth range."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from gp2.data.synthetic import render_scene
from gp2.evaluation import metrics
from gp2.evaluation.metrics import scale_fit_errors, shift_cost, slope_fit_errors
from gp2.experiments.shift_metric import (
    demo_rooms,
    matching_shift,
    properties,
    scale_only_delta1_err,
    shifted,
)

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"


@pytest.fixture(scope="module")
def rooms():
    return demo_rooms()


def test_a_prediction_proportional_to_the_truth_costs_nothing(rooms):
    disparity, mask = rooms
    for scale in (0.31, 1.0, 7.0):
        e_s, e_st = scale_fit_errors(scale * disparity, disparity, mask)
        assert e_s.max() < 1e-12 and e_st.max() < 1e-12
        e_sk, e_skt = slope_fit_errors(scale * disparity, disparity, mask)
        assert e_sk.max() < 1e-9 and e_skt.max() < 1e-9
        assert shift_cost(scale * disparity, disparity, mask).max() < 1e-9


def test_a_power_law_is_fitted_exactly_and_a_shift_is_not(rooms):
    disparity, mask = rooms
    for k in (0.3, 0.5, 0.9, 1.6):
        e_sk, e_skt = slope_fit_errors(torch.where(mask, disparity**k, 0.0), disparity, mask)
        assert e_sk.max() < 1e-9 and e_skt.max() < 1e-9, k
    e_sk, e_skt = slope_fit_errors(shifted(disparity, mask, 0.4), disparity, mask)
    assert e_skt.max() < 1e-9  # scale, slope 1 and the shift: exact
    assert e_sk.min() > 1e-3  # no power law is a shift


def test_the_cost_grows_with_an_injected_shift_and_the_fit_with_a_shift_is_exact(rooms):
    disparity, mask = rooms
    costs = []
    for t in (0.0, 0.05, 0.1, 0.2, 0.4, 0.8):
        shift = shifted(disparity, mask, t)
        costs.append(shift_cost(shift, disparity, mask))
        assert scale_fit_errors(shift, disparity, mask)[1].max() < 1e-9  # a shift explains it
    costs = torch.stack(costs)
    assert (costs[1:] > costs[:-1]).all(), costs  # per room, strictly


def test_the_cost_ignores_the_scale_of_either_map(rooms):
    disparity, mask = rooms
    shift = shifted(disparity, mask, 0.3) * torch.exp(torch.randn(len(disparity)).view(-1, 1, 1, 1))
    base = shift_cost(shift, disparity, mask)
    assert torch.allclose(shift_cost(4.2 * shift, disparity, mask), base, rtol=1e-10, atol=0)
    assert torch.allclose(shift_cost(shift, 0.02 * disparity, mask), base, rtol=1e-10, atol=0)


def test_a_pure_shift_costs_far_more_than_a_range_compression_with_the_same_scale_only_error(
    rooms,
):
    # D = D*^k is what a network that compresses the depth range predicts: not a shift.
    disparity, mask = rooms
    compressed = torch.where(mask, disparity**0.5, 0.0)
    target = float(scale_only_delta1_err(compressed, disparity, mask).median())
    assert target > 0.1  # a distortion the scale-only metric sees
    shift = shifted(disparity, mask, matching_shift(disparity, mask, target))
    reached = float(scale_only_delta1_err(shift, disparity, mask).median())
    assert reached == pytest.approx(target, abs=0.02)
    cost_shift = float(shift_cost(shift, disparity, mask).median())
    cost_compression = float(shift_cost(compressed, disparity, mask).median())
    assert cost_shift >= 3.0 * cost_compression, (cost_shift, cost_compression)
    # Both sides measured: the compression costs nothing, the shift a clear amount (0.021).
    assert cost_compression < 1e-8 and cost_shift > 0.01, (cost_shift, cost_compression)
    # Why the slope is in the null model: with the scale alone (E_s - E_st), the compression
    # reads as 0.86x the shift, and the two cannot be told apart.
    e_s, e_st = scale_fit_errors(compressed, disparity, mask)
    e_s_shift, e_st_shift = scale_fit_errors(shift, disparity, mask)
    scale_only_ratio = float((e_s_shift - e_st_shift).median() / (e_s - e_st).median())
    assert 1.0 <= scale_only_ratio < 1.5, scale_only_ratio


def test_the_committed_figures_are_what_the_metric_gives_now():
    committed = json.loads((RESULTS / "shift_cost.json").read_text(encoding="utf-8"))
    fresh = properties()
    for key in ("compression", "shift"):
        assert committed[key] == pytest.approx(fresh[key], rel=1e-9, abs=1e-10), key  # 0: ~1e-11
    spread = committed["rooms"]["disparity_std_over_median"]
    assert spread == pytest.approx(fresh["rooms"]["disparity_std_over_median"], rel=1e-9)
    for got, want in zip(
        committed["shift_under_noise"]["rows"], fresh["shift_under_noise"]["rows"]
    ):
        assert got == pytest.approx(want, rel=1e-9, abs=1e-10)


def test_the_exponent_searched_on_a_subset_of_a_large_image_gives_the_full_search_costs(
    monkeypatch,
):
    scenes = [render_scene(seed, 192, 256, "indoor", preset="simple") for seed in range(2)]
    depth = torch.from_numpy(np.stack([s["depth"] for s in scenes]).astype(np.float64))[:, None]
    mask = torch.from_numpy(np.stack([s["mask"] for s in scenes]))[:, None]
    disparity = torch.where(mask, 1.0 / torch.where(mask, depth, 1.0), 0.0)
    # A shift and pixel noise: no exact fit anywhere.
    noise = torch.exp(
        0.01 * torch.randn(disparity.shape, generator=torch.Generator().manual_seed(0))
    )
    pred = torch.where(mask, (disparity + 0.8 * disparity[mask].median()) * noise.double(), 0.0)
    assert int(mask.sum(dim=(1, 2, 3)).min()) > 2 * metrics.SLOPE_SEARCH_PIXELS
    subset = shift_cost(pred, disparity, mask)
    monkeypatch.setattr(metrics, "SLOPE_SEARCH_PIXELS", 10**9)
    full = shift_cost(pred, disparity, mask)
    assert (subset > 1e-3).all()
    assert torch.allclose(subset, full, rtol=5e-4, atol=0), (subset, full)  # 1.1e-4 measured


def test_fewer_than_three_valid_pixels_give_nan_and_invalid_pixels_are_ignored(rooms):
    disparity, mask = rooms
    few = torch.zeros_like(mask)
    few[:, :, 0, :2] = True
    assert shift_cost(disparity, disparity, few).isnan().all()
    noisy = torch.where(mask, shifted(disparity, mask, 0.2), torch.nan)
    clean = shifted(disparity, mask, 0.2)
    assert torch.equal(shift_cost(noisy, disparity, mask), shift_cost(clean, disparity, mask))
    # A non-positive predicted disparity has no power: those pixels are left out of the fit.
    negative = torch.where(mask, clean, 0.0)
    negative[:, :, 0, :] = -1.0
    trimmed = mask.clone()
    trimmed[:, :, 0, :] = False
    assert torch.equal(shift_cost(negative, disparity, mask), shift_cost(clean, disparity, trimmed))
