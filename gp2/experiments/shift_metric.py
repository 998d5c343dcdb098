"""What the shift cost reads on the demo's rooms (docs/design.md §6, "shift cost"): a pure
disparity shift against a depth-range compression with the same scale-only delta1 error, with
the slope in the null model (:func:`gp2.evaluation.metrics.shift_cost`) and without it
(``E_s - E_st`` of :func:`gp2.evaluation.metrics.scale_fit_errors`), and a shift's cost under
pixel noise. ``scripts/shift_cost_properties.py`` writes :func:`properties` to
``docs/results/shift_cost.json``; ``tests/test_shift_cost.py`` asserts the same properties."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor

from gp2.data.synthetic import render_scene
from gp2.evaluation import metrics
from gp2.evaluation.metrics import METRICS, scale_fit_errors, shift_cost
from gp2.evaluation.scoring import log_median_shift

# The demo's training rooms: indoor, preset "simple", 32 x 32, scene seeds 0-7.
ROOM_SEEDS = tuple(range(8))


def demo_rooms(
    seeds: tuple[int, ...] = ROOM_SEEDS, size: tuple[int, int] = (32, 32)
) -> tuple[Tensor, Tensor]:
    """True disparity ``[B,1,H,W]`` (1/m, float64, 0 off the mask) of the demo's rooms, and
    their masks."""
    scenes = [render_scene(seed, *size, "indoor", preset="simple") for seed in seeds]
    mask = torch.from_numpy(np.stack([s["mask"] for s in scenes]))[:, None]
    depth_m = torch.from_numpy(np.stack([s["depth"] for s in scenes]).astype(np.float64))[:, None]
    return torch.where(mask, 1.0 / torch.where(mask, depth_m, 1.0), 0.0), mask


def shifted(disparity: Tensor, mask: Tensor, relative_shift: float) -> Tensor:
    """``D* + relative_shift * median(D*)`` per image: a pure shift of that relative size."""
    median = torch.stack([d[m].median() for d, m in zip(disparity, mask)]).view(-1, 1, 1, 1)
    return torch.where(mask, disparity + relative_shift * median, 0.0)


def scale_only_delta1_err(disparity_pred: Tensor, disparity_gt: Tensor, mask: Tensor) -> Tensor:
    """The protocol's scale-only delta1 error of a disparity prediction, per image."""
    log_depth = -torch.log(torch.where(mask, disparity_pred, 1.0))
    depth_gt = torch.where(mask, 1.0 / torch.where(mask, disparity_gt, 1.0), 0.0)
    aligned = log_depth + log_median_shift(log_depth, depth_gt, mask).view(-1, 1, 1, 1)
    return METRICS.get("delta1_err")(torch.exp(aligned), depth_gt, mask)


def matching_shift(disparity: Tensor, mask: Tensor, target: float, steps: int = 40) -> float:
    """The relative shift whose median scale-only delta1 error is ``target`` (bisection over
    [0, 4]; the error grows with the shift)."""
    low, high = 0.0, 4.0
    for _ in range(steps):
        middle = (low + high) / 2
        error = float(
            scale_only_delta1_err(shifted(disparity, mask, middle), disparity, mask).median()
        )
        low, high = (middle, high) if error < target else (low, middle)
    return high


def _costs(disparity_pred: Tensor, disparity: Tensor, mask: Tensor) -> dict[str, float]:
    e_s, e_st = scale_fit_errors(disparity_pred, disparity, mask)
    return {
        "scale_delta1_err": float(scale_only_delta1_err(disparity_pred, disparity, mask).median()),
        "shift_cost": float(shift_cost(disparity_pred, disparity, mask).median()),
        "scale_only_nested_cost": float((e_s - e_st).median()),
        "scale_only_rms_err": float(e_s.median()),
    }


def properties(
    exponent: float = 0.5, noise: tuple[float, ...] = (0.0, 0.01, 0.05), noise_shift: float = 0.8
) -> dict[str, Any]:
    """The figures docs/design.md §6 quotes: the compression ``D = D*^exponent`` and the shift
    with its scale-only delta1 error, each under both costs; a shift of ``noise_shift`` medians
    under multiplicative log-normal pixel noise of each std in ``noise`` (seed 0)."""
    disparity, mask = demo_rooms()
    compressed = torch.where(mask, disparity**exponent, 0.0)
    target = float(scale_only_delta1_err(compressed, disparity, mask).median())
    shift = matching_shift(disparity, mask, target)
    spread = [float(d[m].std() / d[m].median()) for d, m in zip(disparity, mask)]
    generator = torch.Generator().manual_seed(0)
    under_noise = []
    for sigma in noise:
        factor = torch.exp(sigma * torch.randn(disparity.shape, generator=generator).double())
        pred = torch.where(mask, shifted(disparity, mask, noise_shift) * factor, 0.0)
        under_noise.append({"noise_std": sigma, **_costs(pred, disparity, mask)})
    compression, pure_shift = (
        _costs(p, disparity, mask) for p in (compressed, shifted(disparity, mask, shift))
    )
    return {
        "rooms": {"seeds": list(ROOM_SEEDS), "size": [32, 32], "kind": "indoor", "preset": "simple",
                  "disparity_std_over_median": {"min": min(spread), "max": max(spread),
                                                "median": float(np.median(spread))}},
        "search": {"exponent_range": [1 / 8, 8.0], "search_pixels": metrics.SLOPE_SEARCH_PIXELS},
        "compression": {"exponent": exponent, **compression},
        "shift": {"relative_shift": shift, **pure_shift},
        # The compression's shift cost is 0 to the search's tolerance: no ratio of it is kept.
        "scale_only_nested_cost_shift_over_compression": (
            pure_shift["scale_only_nested_cost"] / compression["scale_only_nested_cost"]
        ),
        "shift_under_noise": {"relative_shift": noise_shift, "rows": under_noise},
    }  # fmt: skip
