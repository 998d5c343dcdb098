"""The shift cost measures a disparity shift and nothing else, on the demo's indoor rooms."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gp2.data.synthetic import render_scene
from gp2.evaluation.metrics import METRICS, scale_fit_errors, shift_cost
from gp2.evaluation.scoring import log_median_shift

SEEDS = range(8)


def _rooms() -> tuple[torch.Tensor, torch.Tensor]:
    """True disparity ``[B,1,32,32]`` (1/m) of the demo's rooms, and their masks."""
    scenes = [render_scene(seed, 32, 32, "indoor", preset="simple") for seed in SEEDS]
    mask = torch.from_numpy(np.stack([s["mask"] for s in scenes]))[:, None]
    depth = torch.from_numpy(np.stack([s["depth"] for s in scenes]).astype(np.float64))[:, None]
    return torch.where(mask, 1.0 / torch.where(mask, depth, 1.0), 0.0), mask


@pytest.fixture(scope="module")
def rooms():
    return _rooms()


def _shifted(disparity, mask, t):
    """``D* + t * median(D*)`` per room: a pure shift of relative size ``t``."""
    median = torch.stack([d[m].median() for d, m in zip(disparity, mask)]).view(-1, 1, 1, 1)
    return torch.where(mask, disparity + t * median, 0.0)


def _scale_only_delta(disparity_pred, disparity_gt, mask) -> torch.Tensor:
    """The protocol's scale-only delta1 error of a disparity prediction, per room."""
    log_depth = -torch.log(torch.where(mask, disparity_pred, 1.0))
    depth_gt = torch.where(mask, 1.0 / torch.where(mask, disparity_gt, 1.0), 0.0)
    aligned = log_depth + log_median_shift(log_depth, depth_gt, mask).view(-1, 1, 1, 1)
    return METRICS.get("delta1_err")(torch.exp(aligned), depth_gt, mask)


def test_a_prediction_proportional_to_the_truth_costs_nothing(rooms):
    disparity, mask = rooms
    for scale in (0.31, 1.0, 7.0):
        e_s, e_st = scale_fit_errors(scale * disparity, disparity, mask)
        assert e_s.max() < 1e-12 and e_st.max() < 1e-12
        assert shift_cost(scale * disparity, disparity, mask).max() < 1e-12


def test_the_cost_grows_with_an_injected_shift_and_the_fit_with_a_shift_is_exact(rooms):
    disparity, mask = rooms
    costs = []
    for t in (0.0, 0.05, 0.1, 0.2, 0.4, 0.8):
        shifted = _shifted(disparity, mask, t)
        costs.append(shift_cost(shifted, disparity, mask))
        assert scale_fit_errors(shifted, disparity, mask)[1].max() < 1e-9  # a shift explains it
    costs = torch.stack(costs)
    assert (costs[1:] > costs[:-1]).all(), costs  # per room, strictly


def test_the_cost_ignores_the_scale_of_either_map(rooms):
    disparity, mask = rooms
    shifted = _shifted(disparity, mask, 0.3) * torch.exp(torch.randn(len(SEEDS)).view(-1, 1, 1, 1))
    base = shift_cost(shifted, disparity, mask)
    assert torch.allclose(shift_cost(4.2 * shifted, disparity, mask), base, rtol=1e-10, atol=0)
    assert torch.allclose(shift_cost(shifted, 0.02 * disparity, mask), base, rtol=1e-10, atol=0)


@pytest.mark.xfail(
    strict=True,
    reason="over a room's disparity range (std/median 0.4) D*^0.5 lies within E_st = 0.022 of "
    "an affine map, so the nested cost reads a range compression as 0.86x a pure shift of the "
    "same scale-only delta1 error (1.2x apart, not 3x; 1.5-2.9x at 10-100x depth ranges)",
)
def test_a_pure_shift_costs_far_more_than_a_range_compression_with_the_same_scale_only_error(
    rooms,
):
    # D = D*^k is what a network that compresses the depth range predicts: not a shift.
    disparity, mask = rooms
    compressed = torch.where(mask, disparity**0.5, 0.0)
    target = float(_scale_only_delta(compressed, disparity, mask).median())
    assert target > 0.1  # a distortion the scale-only metric sees
    low, high = 0.0, 4.0  # the shift with the same median scale-only delta1 error
    for _ in range(40):
        t = (low + high) / 2
        delta = float(_scale_only_delta(_shifted(disparity, mask, t), disparity, mask).median())
        low, high = (t, high) if delta < target else (low, t)
    shifted = _shifted(disparity, mask, high)
    reached = float(_scale_only_delta(shifted, disparity, mask).median())
    assert reached == pytest.approx(target, abs=0.02)
    cost_shift = float(shift_cost(shifted, disparity, mask).median())
    cost_compression = float(shift_cost(compressed, disparity, mask).median())
    assert cost_shift >= 3.0 * cost_compression, (cost_shift, cost_compression)


def test_fewer_than_three_valid_pixels_give_nan_and_invalid_pixels_are_ignored(rooms):
    disparity, mask = rooms
    few = torch.zeros_like(mask)
    few[:, :, 0, :2] = True
    assert shift_cost(disparity, disparity, few).isnan().all()
    noisy = torch.where(mask, _shifted(disparity, mask, 0.2), torch.nan)
    clean = _shifted(disparity, mask, 0.2)
    assert torch.equal(shift_cost(noisy, disparity, mask), shift_cost(clean, disparity, mask))
