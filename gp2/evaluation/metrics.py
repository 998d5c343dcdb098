"""Depth and point-cloud error metrics: pure functions, per image, over valid pixels only.

Every depth metric has the signature ``metric(depth_pred, depth_gt, mask) -> Tensor[B]``: both
depths are ``[B,1,H,W]`` in the same unit (the prediction already aligned to the GT), ``mask``
a bool map of that shape. Invalid pixels may hold anything (0, inf, NaN) and never reach a value.
Point metrics take camera-frame points ``[B,H,W,3]`` and the same ``[B,1,H,W]`` mask.

All values are fractions or plain units (no x100): ``delta1_err`` is the share of valid pixels
with ``max(d/d*, d*/d) > 1.25`` (an error rate, lower is better), as the official GP² code.
Datasets are summarised by :func:`mean_over_images`: the mean of the per-image values over the
images with more than ``MIN_VALID_PIXELS`` valid pixels.

:func:`scale_fit_errors`, :func:`slope_fit_errors` and :func:`shift_cost` take disparities
instead (they measure the prediction before any alignment), so they are not in the ``METRICS``
registry of depth metrics; datasets summarise the shift cost by its median over images.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import Tensor

from gp2.geometry import (
    check_map_and_mask,
    masked_mean,
    num_valid,
)
from gp2.registry import METRICS

# The exponent search of slope_fit_errors: log a on a grid over [-log 8, log 8] (neighbours
# 0.13 apart), then finer grids of 9 points across the best point's neighbours, each a quarter
# of the last spacing (0.13 / 4^14 ~ 5e-10), every grid's points in one batched evaluation.
SLOPE_LOG_RANGE = math.log(8.0)
SLOPE_GRID = 33
SLOPE_POINTS = 9
SLOPE_LEVELS = 14
# Pixels per image the exponent is searched on (the errors themselves use every valid pixel).
SLOPE_SEARCH_PIXELS = 16384
MIN_VALID_PIXELS = 10  # official GP² eval: an image counts when it has *more than* 10 valid pixels
DEPTH_METRICS = (
    "delta1_err",
    "rel",
    "sq_rel",
    "rmse",
    "rmse_log",
    "log10",
    "delta2_err",
    "delta3_err",
    "silog",
)
POINT_METRICS = ("point_rmse", "point_rel")


@dataclass(frozen=True)
class DepthTerms:
    """What every depth metric is made of, computed once per (prediction, GT) pair.

    ``diff = d - d*`` and ``log_ratio = log d - log d*`` are exactly 0 at invalid pixels (both
    depths are replaced by 1 there first), so a per-image mean is a plain sum over ``count``.
    """

    valid: Tensor
    count: Tensor
    depth_gt: Tensor
    diff: Tensor
    log_ratio: Tensor

    def mean(self, x: Tensor) -> Tensor:
        """Per-image mean ``[B]`` of a map that is 0 (or False) at invalid pixels."""
        if x.dtype == torch.bool:
            return torch.count_nonzero(x, dim=(1, 2, 3)).to(self.count.dtype) / self.count
        return x.sum(dim=(1, 2, 3)) / self.count


def depth_terms(depth_pred: Tensor, depth_gt: Tensor, mask: Tensor) -> DepthTerms:
    """The shared terms over ``mask`` and finite, positive depths on both sides."""
    check_map_and_mask(depth_pred, mask, "depth_pred")
    check_map_and_mask(depth_gt, mask, "depth_gt")
    inf = float("inf")  # x > 0 & x < inf is False for NaN too: isfinite without its extra passes
    valid = mask & (depth_gt > 0) & (depth_gt < inf) & (depth_pred > 0) & (depth_pred < inf)
    one = torch.ones((), dtype=depth_pred.dtype, device=depth_pred.device)
    # torch.where *before* log/division: no NaN or inf is ever created at invalid pixels.
    pred, gt = torch.where(valid, depth_pred, one), torch.where(valid, depth_gt, one)
    count = num_valid(valid).clamp(min=1).to(depth_pred.dtype)
    return DepthTerms(valid, count, gt, pred - gt, torch.log(pred) - torch.log(gt))


def _rel(t: DepthTerms) -> Tensor:
    return t.mean(t.diff.abs() / t.depth_gt)


def _sq_rel(t: DepthTerms) -> Tensor:
    return t.mean(t.diff**2 / t.depth_gt)


def _rmse(t: DepthTerms) -> Tensor:
    return torch.sqrt(t.mean(t.diff**2))


def _rmse_log(t: DepthTerms) -> Tensor:
    return torch.sqrt(t.mean(t.log_ratio**2))


def _log10(t: DepthTerms) -> Tensor:
    return t.mean(t.log_ratio.abs()) / math.log(10.0)


def _silog(t: DepthTerms) -> Tensor:
    return torch.sqrt((t.mean(t.log_ratio**2) - t.mean(t.log_ratio) ** 2).clamp(min=0.0))


def _delta(threshold: float):
    def formula(t: DepthTerms) -> Tensor:
        # |log(d/d*)| > log(thr)  <=>  max(d/d*, d*/d) > thr; invalid pixels have log ratio 0.
        return t.mean(t.log_ratio.abs() > math.log(threshold))

    return formula


# name -> (the formula over the shared terms, the docstring of the registered metric).
_FORMULAS: dict[str, tuple[Callable[[DepthTerms], Tensor], str]] = {
    "rel": (_rel, "AbsRel: mean ``|d - d*| / d*`` per image, ``[B]``."),
    "sq_rel": (_sq_rel, "SqRel: mean ``(d - d*)^2 / d*`` per image, ``[B]`` (unit of depth)."),
    "rmse": (_rmse, "RMSE: ``sqrt(mean (d - d*)^2)`` per image, ``[B]`` (unit of depth)."),
    "rmse_log": (
        _rmse_log,
        "RMSE of natural-log depth: ``sqrt(mean (log d - log d*)^2)`` per image, ``[B]``.",
    ),
    "log10": (_log10, "Mean ``|log10 d - log10 d*|`` per image, ``[B]``."),
    "silog": (
        _silog,
        "Scale-invariant log error (Eigen, lambda 1): ``sqrt(mean e^2 - (mean e)^2)``, ``e`` "
        "the natural-log ratio; per image, ``[B]``. Zero for any ``d = s * d*``.",
    ),
    "delta1_err": (
        _delta(1.25),
        "delta < 1.25 as an error rate: share of pixels with ratio > 1.25 per image, ``[B]``.",
    ),
    "delta2_err": (_delta(1.25**2), "Share of pixels with ratio > 1.25^2 per image, ``[B]``."),
    "delta3_err": (_delta(1.25**3), "Share of pixels with ratio > 1.25^3 per image, ``[B]``."),
}


def _registered_metric(name: str, formula: Callable[[DepthTerms], Tensor], doc: str):
    def metric(depth_pred: Tensor, depth_gt: Tensor, mask: Tensor) -> Tensor:
        return formula(depth_terms(depth_pred, depth_gt, mask))

    metric.__name__ = metric.__qualname__ = name
    metric.__doc__ = doc
    return metric


for _name, (_formula, _doc) in _FORMULAS.items():
    METRICS.register(_name)(_registered_metric(_name, _formula, _doc))


def _point_distance(points_pred: Tensor, points_gt: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
    if points_pred.shape != points_gt.shape or points_pred.ndim != 4 or points_pred.shape[-1] != 3:
        raise ValueError(
            f"points must both be [B,H,W,3], got {tuple(points_pred.shape)} and "
            f"{tuple(points_gt.shape)}"
        )
    if mask.shape != (points_gt.shape[0], 1, *points_gt.shape[1:3]) or mask.dtype != torch.bool:
        raise ValueError(f"mask must be bool [B,1,H,W] like the points, got {tuple(mask.shape)}")
    finite = points_pred.isfinite().all(-1) & points_gt.isfinite().all(-1)
    valid = mask & finite[:, None]
    diff = torch.where(finite[..., None], points_pred - points_gt, 0.0)
    return diff.norm(dim=-1)[:, None], valid


@METRICS.register("point_rmse")
def point_rmse(points_pred: Tensor, points_gt: Tensor, mask: Tensor) -> Tensor:
    """Pointwise RMSE ``sqrt(mean ||p - p*||^2)`` per image, ``[B]`` (unit of the points)."""
    distance, valid = _point_distance(points_pred, points_gt, mask)
    return torch.sqrt(masked_mean(distance**2, valid))


@METRICS.register("point_rel")
def point_rel(points_pred: Tensor, points_gt: Tensor, mask: Tensor) -> Tensor:
    """Relative point error ``mean ||p - p*|| / ||p*||`` per image, ``[B]``."""
    distance, valid = _point_distance(points_pred, points_gt, mask)
    norm_gt = torch.where(mask[:, 0], points_gt.nan_to_num().norm(dim=-1), 0.0)[:, None]
    valid = valid & (norm_gt > 0)
    return masked_mean(distance / torch.where(valid, norm_gt, 1.0), valid)


def depth_metrics(
    depth_pred: Tensor, depth_gt: Tensor, mask: Tensor, names: tuple[str, ...] = DEPTH_METRICS
) -> dict[str, Tensor]:
    """Every metric in ``names`` per image, ``{name: [B]}``: the built-in ones share one
    :func:`depth_terms`; any other name is looked up in ``METRICS``."""
    terms = depth_terms(depth_pred, depth_gt, mask)
    return {
        name: _FORMULAS[name][0](terms)
        if name in _FORMULAS
        else METRICS.get(name)(depth_pred, depth_gt, mask)
        for name in names
    }


def mean_over_images(values: list[float], num_valid_pixels: list[int]) -> float | None:
    """Mean of per-image ``values`` over images with more than ``MIN_VALID_PIXELS`` valid
    pixels; ``None`` when no image qualifies (never a silent NaN)."""
    kept = [v for v, n in zip(values, num_valid_pixels) if n > MIN_VALID_PIXELS]
    return sum(kept) / len(kept) if kept else None


# --- ordinal ground truth (DIW) ------------------------------------------------------------------

# An ordinal pair: (yA, xA, yB, xB, rel) in pixels of the map, rel = +1 when point A is farther
# than point B (DIW's ``>``), -1 when it is nearer.
PAIR_FIELDS = ("yA", "xA", "yB", "xB", "rel")


def ordinal_errors(log_disparity: Tensor, pairs: Tensor) -> Tensor:
    """Per pair ``[N]`` float 0/1: does the prediction order the pair wrongly? As the official
    GP² code: an error when ``(pred[B] > pred[A]) != (rel > 0)``, ``pred`` a map in which larger
    is nearer (log-disparity, or disparity: any increasing function of it gives the same order).

    ``log_disparity``: ``[H,W]`` (or ``[1,1,H,W]``); ``pairs``: ``[N,5]`` integer
    (:data:`PAIR_FIELDS`), inside the map."""
    values = log_disparity.reshape(log_disparity.shape[-2:])
    pairs = pairs.reshape(-1, len(PAIR_FIELDS)).long().to(values.device)
    at_a = values[pairs[:, 0], pairs[:, 1]]
    at_b = values[pairs[:, 2], pairs[:, 3]]
    return ((at_b > at_a) != (pairs[:, 4] > 0)).float()


def whdr(errors: list[float]) -> float | None:
    """The weighted human disagreement rate of DIW (one pair per image, unit weights): the mean
    of the per-pair errors over every pair, ``None`` over none."""
    return sum(errors) / len(errors) if errors else None


def scale_fit_errors(
    disparity_pred: Tensor, disparity_gt: Tensor, mask: Tensor
) -> tuple[Tensor, Tensor]:
    """``(E_s, E_st)`` per image, ``[B]`` each: the relative disparity error left after the best
    scale, and after the best scale and shift.

        ``E_s  = min_s    RMS(s * D / D* - 1)``
        ``E_st = min_s,t  RMS((s * D + t) / D* - 1)``

    over ``mask`` (finite, ``D* > 0``), in closed form (two small least-squares problems in
    float64, solved through their residuals so that a perfect fit gives 0 to rounding). Both are
    invariant to the scale of either map. ``E_st <= E_s`` always; where a shift cannot be told
    from a scale (a constant ``D*``), ``E_st = E_s``. NaN with fewer than 3 valid pixels.
    """
    pred, gt, valid = _disparity_columns(disparity_pred, disparity_gt, mask)
    ratio = torch.where(valid, pred / torch.where(valid, gt, 1.0), 0.0)
    return _Fit.of(gt, valid).errors(ratio)


def slope_fit_errors(
    disparity_pred: Tensor, disparity_gt: Tensor, mask: Tensor
) -> tuple[Tensor, Tensor]:
    """``(E_sk, E_skt)`` per image, ``[B]`` each: :func:`scale_fit_errors` of the prediction
    raised to its best power, ``D^a`` (a log-log slope ``1/a``: a compressed or stretched depth
    range), with and without a shift (docs/design.md §6, "shift cost").

        ``E_sk  = min_s,a    RMS(s * D^a / D* - 1)``
        ``E_skt = min_s,a,t  RMS((s * D^a + t) / D* - 1)``

    over ``mask`` where ``D > 0``, ``a`` in ``[1/8, 8]``. Closed form in ``s, t`` for each
    ``a``; ``a`` by a grid over ``log a`` and finer grids about its best point, separately for
    each error, on at most :data:`SLOPE_SEARCH_PIXELS` of the valid pixels (deterministic; to
    ~5e-10 in ``log a``: an exact power law leaves ``E_sk`` below 1e-9). ``E_skt <= E_sk`` always
    (the shifted fit is also tried at ``E_sk``'s exponent). Both are invariant to the scale of
    either map; NaN with fewer than 3 valid pixels."""
    pred, gt, valid = _disparity_columns(disparity_pred, disparity_gt, mask)
    valid = valid & (pred > 0)
    log_pred = torch.log(torch.where(valid, pred, 1.0))
    # About its mean, so that D^a stays in range at any scale of D and any a.
    mean = log_pred.where(valid, 0.0).sum(1) / valid.sum(1).clamp_min(1)
    log_pred = torch.where(valid, log_pred - mean[:, None], 0.0)
    log_gt = torch.where(valid, torch.log(torch.where(valid, gt, 1.0)), 0.0)
    every = _PowerColumns(log_pred, log_gt, gt, _Fit.of(gt, valid))
    search = every.subset(SLOPE_SEARCH_PIXELS)
    e_s, e_st = every.errors(torch.stack(_refined_minima(search), 1))  # at [a_sk, a_skt]
    # The shifted fit at E_sk's exponent is never worse than E_sk: nested whatever was found.
    return e_s[:, 0], torch.minimum(e_st[:, 0], e_st[:, 1])


def shift_cost(disparity_pred: Tensor, disparity_gt: Tensor, mask: Tensor) -> Tensor:
    """What an unknown disparity shift costs a prediction, ``E_sk - E_skt >= 0`` per image,
    ``[B]`` (:func:`slope_fit_errors`): the part of its relative disparity error that a shift
    removes and no power law does. 0 for a geometry-preserving prediction (``D = c * D*``),
    for a compressed or stretched depth range (``D = c * D*^k``), and wherever a shift cannot be
    told from a scale and a slope; grows with an injected shift; invariant to scale. On a
    narrow disparity range a shift is nearly a power law, and only the part that is not counts
    here (docs/design.md §6 has the figures)."""
    e_sk, e_skt = slope_fit_errors(disparity_pred, disparity_gt, mask)
    return (e_sk - e_skt).clamp_min(0.0)


def _disparity_columns(
    disparity_pred: Tensor, disparity_gt: Tensor, mask: Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    check_map_and_mask(disparity_pred, mask, "disparity_pred")
    check_map_and_mask(disparity_gt, mask, "disparity_gt")
    pred, gt = disparity_pred.double().flatten(1), disparity_gt.double().flatten(1)
    return pred, gt, mask.flatten(1) & pred.isfinite() & gt.isfinite() & (gt > 0)


class _Fit(NamedTuple):
    """What every fit of one image set shares: the valid pixels as 0/1 weights ``[B,N]``, their
    count ``[B]``, and the shift column ``1/D*`` at unit RMS over them, with its sum."""

    weight: Tensor
    count: Tensor
    shift: Tensor
    shift_sum: Tensor

    @staticmethod
    def of(gt: Tensor, valid: Tensor) -> _Fit:
        weight = valid.double()
        count = weight.sum(-1)
        inverse = weight / torch.where(valid, gt, 1.0)
        # Each column at unit RMS: the 2x2 systems stay well conditioned whatever the scales.
        inverse = inverse / _rms(inverse, count)[..., None]
        return _Fit(weight, count, inverse, inverse.sum(-1))

    def widened(self) -> _Fit:
        """The same fit with a singleton dimension before the pixels: ``[B,1,N]``, ``[B,1]``,
        to score several ratios ``[B,K,N]`` of each image at once."""
        return _Fit(self.weight[:, None], self.count[:, None], self.shift[:, None],
                    self.shift_sum[:, None])  # fmt: skip

    def errors(self, ratio: Tensor) -> tuple[Tensor, Tensor]:
        """``(min_s RMS(s * ratio - 1), min_s,t RMS(s * ratio + t / D* - 1))`` over the last
        dimension of ``ratio`` (pixels; 0 off the valid ones), per row; NaN with fewer than 3
        valid pixels."""
        ratio = ratio / _rms(ratio, self.count)[..., None]
        a_rr, a_ru, a_uu = self.count, (ratio * self.shift).sum(-1), self.count  # unit RMS
        b_r, b_u = ratio.sum(-1), self.shift_sum
        scale = b_r / a_rr.clamp_min(1e-300)
        e_s = _rms((scale[..., None] * ratio - 1.0) * self.weight, self.count)
        det = a_rr * a_uu - a_ru**2
        identifiable = det > 1e-9 * a_rr * a_uu  # else the shift column is the scale column
        safe = torch.where(identifiable, det, 1.0)
        s = (a_uu * b_r - a_ru * b_u) / safe
        t = (a_rr * b_u - a_ru * b_r) / safe
        residual = (s[..., None] * ratio + t[..., None] * self.shift - 1.0) * self.weight
        e_st = torch.where(identifiable, _rms(residual, self.count), e_s)
        e_st = torch.minimum(e_st, e_s)  # the two-parameter fit is never worse, to rounding
        enough = self.count >= 3
        return e_s.where(enough, math.nan), e_st.where(enough, math.nan)


class _PowerColumns(NamedTuple):
    """``[B,N]`` columns of :func:`slope_fit_errors`: ``log D`` about its mean and ``log D*``
    (0 off the valid pixels), ``D*``, and the fit's shared columns."""

    log_pred: Tensor
    log_gt: Tensor
    gt: Tensor
    fit: _Fit

    def errors(self, log_a: Tensor) -> tuple[Tensor, Tensor]:
        """:meth:`_Fit.errors` of ``D^a / D*``, ``a = exp(log_a)``, for ``K`` exponents per
        image: ``log_a`` ``[B,K]``, errors ``[B,K]``."""
        power = torch.exp(log_a)[..., None] * self.log_pred[:, None] - self.log_gt[:, None]
        return self.fit.widened().errors(torch.exp(power) * self.fit.weight[:, None])

    def subset(self, at_most: int) -> _PowerColumns:
        """The columns on at most ``at_most`` valid pixels per row, evenly strided over them
        (all of them where there are fewer): where the exponent is searched, so that a large
        image costs no more than a small one there."""
        picked = []
        for valid in self.fit.weight > 0:  # per image: every stride-th valid pixel
            where = valid.nonzero()[:, 0]
            picked.append(where[:: max(1, -(-len(where) // at_most))])
        width = max(max(len(where) for where in picked), 1)
        index = torch.zeros(len(picked), width, dtype=torch.long, device=self.gt.device)
        kept = torch.zeros(len(picked), width, dtype=torch.bool, device=self.gt.device)
        for row, where in enumerate(picked):
            index[row, : len(where)], kept[row, : len(where)] = where, True
        log_pred, log_gt, gt = (c.gather(1, index) for c in (self.log_pred, self.log_gt, self.gt))
        return _PowerColumns(log_pred * kept, log_gt * kept, gt.where(kept, 1.0), _Fit.of(gt, kept))


def _refined_minima(columns: _PowerColumns) -> tuple[Tensor, Tensor]:
    """Per image, the ``log a`` that minimises ``E_s`` and the one that minimises ``E_st`` of
    ``columns.errors``: the best point of a grid over ``log a``, then of ever finer grids
    centred on it (so never worse than any point tried; an exponent on the first grid, such as
    ``a = 1``, stays exact). Both searches share each batched evaluation."""
    images = len(columns.log_pred)
    grid = torch.linspace(
        -SLOPE_LOG_RANGE, SLOPE_LOG_RANGE, SLOPE_GRID, dtype=torch.float64,
        device=columns.log_pred.device,
    )  # fmt: skip
    points = grid.expand(images, 2, SLOPE_GRID)  # [B, which error, K]: both share the first
    values = torch.stack(columns.errors(points[:, 0]), 1)
    step = float(grid[1] - grid[0])
    for level in range(SLOPE_LEVELS + 1):
        best = points.gather(-1, values.nan_to_num(math.inf).argmin(-1, keepdim=True))
        if level == SLOPE_LEVELS:
            break
        offsets = torch.linspace(-step, step, SLOPE_POINTS, dtype=torch.float64,
                                 device=best.device)  # fmt: skip
        points, step = best + offsets, 2 * step / (SLOPE_POINTS - 1)
        e_s, e_st = columns.errors(points.reshape(images, -1))
        values = torch.stack([e_s[:, :SLOPE_POINTS], e_st[:, SLOPE_POINTS:]], 1)
    return best[:, 0, 0], best[:, 1, 0]


def _rms(values: Tensor, count: Tensor) -> Tensor:
    return torch.sqrt((values * values).sum(-1) / count.clamp_min(1.0))
