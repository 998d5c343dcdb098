"""One prediction of one sample -> one row of numbers: pure functions (docs/design.md §6).

The path, in order, each step once:

1. :func:`prepare_sample`: check the GT is depth, crop the protocol's border and, for a GT on a
   coarser grid than the image (``gt_scale``: ETH3D's release), move the intrinsics to the GT's
   grid (the image stays full-size: the network input is resized from it);
2. :func:`frame_prediction`: check the prediction (space, shape, aspect, values) and resize it
   bilinearly to the GT, as the official GP² code does: in its own space for the scale
   alignment (log space for a log-depth model) and in disparity for the scale-and-shift one
   (the official ``pred.exp()`` path), a :class:`FramedPrediction` carrying both (a saved
   prediction that carries its disparity, see ``gp2.evaluation.predictions``, keeps it);
3. :func:`align_framed`: align it both ways on the protocol's valid pixels
   (``Alignment.SCALE``: median scale in log depth; ``Alignment.SCALE_SHIFT``: least-squares
   scale and shift in disparity), giving a :class:`ScoredSample`;
4. :func:`score_aligned`: depth (and point) metrics per alignment, then the row hooks: the
   built-in geometry metrics (``shift_cost``, ``scale_right_angle_err_deg``) and any
   the caller adds. A hook maps a :class:`ScoredSample` to more columns of the row, so that an
   experiment adds e.g. planarity without a loop of its own.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from gp2.evaluation.metrics import (
    POINT_METRICS,
    depth_metrics,
    ordinal_errors,
    shift_cost,
)
from gp2.evaluation.planarity import planarity_error, right_angle_error
from gp2.evaluation.protocols import (
    Protocol,
    crop_border,
    crop_border_sample,
    valid_mask,
)
from gp2.geometry import (
    align_disparity_to_depth,
    depth_to_disparity,
    depth_to_log_depth,
    disparity_to_log_depth,
    log_depth_to_disparity,
    num_valid,
    resize_intrinsics,
    unproject,
)
from gp2.registry import METRICS
from gp2.structures import Alignment, PredictionSpace, Sample, TargetKind

PREDICTION_SPACES = tuple(space.value for space in PredictionSpace)
ALIGNMENTS = tuple(Alignment)
# Which alignment a model's declared output space makes the default one to report.
DEFAULT_ALIGNMENT = {
    PredictionSpace.LOG_DEPTH: Alignment.SCALE,
    PredictionSpace.DEPTH: Alignment.SCALE,
    PredictionSpace.DISPARITY: Alignment.SCALE_SHIFT,
    PredictionSpace.LOG_DISPARITY: Alignment.SCALE_SHIFT,
}
# A prediction whose aspect ratio differs more than this (plus what rounding its sides to a
# multiple of 32 can do) from the GT's is the wrong image, or transposed.
ASPECT_TOLERANCE = 0.1


class Frame(str, Enum):
    """What view a prediction map frames (at any resolution)."""

    SAMPLE = "sample"  # the border-cropped sample the predictor was given (a model's output)
    SERVED = "served"  # the dataset's image as served, before the border crop (saved files)


@dataclass(frozen=True)
class ScoredSample:
    """One sample with its prediction aligned both ways, what a :data:`RowHook` sees.

    All maps ``[1,1,H,W]`` on the prediction's device, at the (border-cropped) GT resolution;
    depths in the GT's unit (metres); the sample's intrinsics are in pixels of that grid.
    ``disparity`` is the prediction's own disparity, resized in disparity (before any
    alignment; for a ``disparity`` prediction, its values as given).
    """

    sample: Sample
    protocol: Protocol
    valid: Tensor
    aligned: dict[Alignment, Tensor]
    depth_gt: Tensor
    disparity: Tensor


# A row hook returns more columns for the row of one sample: the same keys for every sample,
# None where a value cannot be computed (a CSV needs one header).
RowHook = Callable[[ScoredSample], dict[str, float | None]]


# --- 1. the sample -------------------------------------------------------------------------------


def prepare_sample(sample: Sample, protocol: Protocol) -> Sample:
    """Check the GT is depth, crop the border, and remember the uncropped frame
    (``uncropped_size``, ``border_crop``). A sample whose GT is on a coarser grid
    (``gt_scale``) keeps its full-size image, for the network; its intrinsics move to the GT's
    grid, where every score is computed."""
    if sample.get("target_kind", TargetKind.DEPTH) != TargetKind.DEPTH:
        raise ValueError(
            f"sample {sample.get('id')}: evaluation needs depth GT, the dataset serves "
            f"{sample.get('target_kind')} (build it with supervision='metric')"
        )
    coarser = sample.get("gt_scale", 1) != 1
    if coarser and protocol.border_crop:
        raise ValueError(
            f"sample {sample.get('id')}: protocol {protocol.name} crops a border, which a GT on "
            f"a coarser grid than its image (gt_scale {sample['gt_scale']}) does not support"
        )
    cropped = dict(crop_border_sample(sample, protocol.border_crop))  # never the caller's dict
    gt_size = tuple(sample["target"].shape[-2:])
    if coarser and sample.get("intrinsics") is not None:
        image_size = tuple(sample["image"].shape[-2:])
        cropped["intrinsics"] = resize_intrinsics(sample["intrinsics"], image_size, gt_size)
    cropped["uncropped_size"] = gt_size
    cropped["border_crop"] = protocol.border_crop
    return cropped


def image_on_gt_grid(sample: Sample) -> Tensor:
    """The sample's image ``[3,H,W]`` on its GT's grid: itself, or box-averaged
    (``cv2.INTER_AREA``) from a full-size image over a coarser GT (``gt_scale``), for drawing
    it beside the maps that are scored."""
    image, size = sample["image"], tuple(sample["target"].shape[-2:])
    if tuple(image.shape[-2:]) == size:
        return image
    array = image.permute(1, 2, 0).cpu().numpy()
    resized = cv2.resize(array, (size[1], size[0]), interpolation=cv2.INTER_AREA)
    return torch.from_numpy(np.ascontiguousarray(resized)).permute(2, 0, 1)


# --- 2. the prediction, checked and at the GT's resolution ---------------------------------------


def resize_prediction(values: Tensor, size: tuple[int, int]) -> Tensor:
    """``[h,w]``/``[1,h,w]``/``[1,1,h,w]`` -> ``[1,1,H,W]``, bilinear (align_corners=False)."""
    values = values.reshape(1, 1, *values.shape[-2:]).float()
    if tuple(values.shape[-2:]) == tuple(size):
        return values
    return F.interpolate(values, size=size, mode="bilinear", align_corners=False)


def check_prediction(
    values: Tensor, space: PredictionSpace | str, frame_size: tuple[int, int], sample_id: str
) -> None:
    """Raise ``ValueError`` naming the sample when a prediction cannot be in ``space`` or does not
    have the aspect ratio of the view it frames (``frame_size``)."""
    space = PredictionSpace(space)
    squeezed = values.squeeze()
    if squeezed.ndim != 2:
        raise ValueError(
            f"sample {sample_id}: prediction must be one map [H,W], got {tuple(values.shape)}"
        )
    height, width = squeezed.shape
    aspect, gt_aspect = width / height, frame_size[1] / frame_size[0]
    if abs(aspect / gt_aspect - 1.0) > ASPECT_TOLERANCE + 16 / min(height, width):
        raise ValueError(
            f"sample {sample_id}: prediction is {height}x{width} but the GT is "
            f"{frame_size[0]}x{frame_size[1]} (aspect {aspect:.3f} vs {gt_aspect:.3f}): "
            "wrong file, or transposed?"
        )
    if not bool(torch.isfinite(squeezed).all()):
        raise ValueError(f"sample {sample_id}: prediction holds NaN or inf values")
    positive = float((squeezed > 0).float().mean())
    # Depth must be positive everywhere; an affine-invariant disparity (MiDaS, DPT) may dip to
    # <= 0 where it is far, but a map mostly <= 0 is log values or the wrong sign.
    depth_bad = space is PredictionSpace.DEPTH and positive < 1.0
    if depth_bad or (space is PredictionSpace.DISPARITY and positive < 0.5):
        where = "everywhere" if space is PredictionSpace.DEPTH else "at most pixels"
        raise ValueError(
            f"sample {sample_id}: a {space} prediction must be > 0 {where}, but "
            f"{100 * positive:.1f} % are (minimum {float(squeezed.min()):.4g}). Log values? "
            f"Pass the right --space (one of {', '.join(PREDICTION_SPACES)})."
        )


class FramedPrediction(Tensor):
    """A prediction at the GT's size, in its own space (resized there), that also carries
    ``disparity``: the disparity the prediction stands for, resized *in disparity* (what the
    scale-and-shift alignment fits, as the official GP² code's UTSS metrics do). It is a
    tensor so that every consumer of framed maps (a prediction writer) keeps working; the
    extra map is lost by any tensor operation, and :func:`align_framed` then derives the
    disparity from the own-space map (the same when no resize happened)."""

    disparity: Tensor | None


def as_framed(values: Tensor, disparity: Tensor) -> FramedPrediction:
    """``values`` as a :class:`FramedPrediction` carrying ``disparity``."""
    framed = values.as_subclass(FramedPrediction)
    framed.disparity = disparity
    return framed


def disparity_of(values: Tensor, space: PredictionSpace | str) -> Tensor:
    """The disparity a (checked) prediction in ``space`` stands for (up to its unknowns)."""
    return log_depth_and_disparity(values, space)[1]


def frame_prediction(
    values: Tensor,
    space: PredictionSpace | str,
    sample: Sample,
    frame: Frame = Frame.SAMPLE,
    device: str | torch.device | None = None,
) -> Tensor:
    """A prediction (any resolution, in ``space``, framing ``frame``) checked once and brought to
    the (border-cropped) GT: ``[1,1,H,W]`` float32 on ``device`` (default: where it is).

    A ``Frame.SERVED`` map is resized to the uncropped size and cropped like the GT, unless it
    already has the cropped GT size (what the evaluator saves); the final resize runs on
    ``device``, as the scoring does. The disparity the result carries is resized in disparity
    the same way, from the prediction's own (:func:`disparity_of`) or, for a prediction that
    carries one (a :class:`FramedPrediction` read back from a saved file), from that one.
    """
    carried = getattr(values, "disparity", None)
    values = values.as_subclass(Tensor)
    gt_size = tuple(sample["target"].shape[-2:])
    crop = sample.get("border_crop", 0)
    served = frame is Frame.SERVED and crop > 0 and tuple(values.shape[-2:]) != gt_size
    frame_size = sample["uncropped_size"] if served else gt_size
    check_prediction(values, space, frame_size, sample["id"])
    if carried is None:
        disparity = disparity_of(values, space)
    else:
        disparity = carried.as_subclass(Tensor)
        check_carried_disparity(disparity, values, sample["id"])
    if served:
        values = crop_border(resize_prediction(values, frame_size), crop)
        disparity = crop_border(resize_prediction(disparity, frame_size), crop)
    if device is not None:
        values, disparity = values.to(device), disparity.to(device)
    return as_framed(resize_prediction(values, gt_size), resize_prediction(disparity, gt_size))


def check_carried_disparity(disparity: Tensor, values: Tensor, sample_id: str) -> None:
    """``ValueError`` naming the sample unless a carried disparity is a finite map of the
    prediction's size."""
    if disparity.squeeze().shape != values.squeeze().shape:
        raise ValueError(
            f"sample {sample_id}: the disparity map is {tuple(disparity.shape)}, the prediction "
            f"{tuple(values.shape)}; they must have one size"
        )
    if not bool(torch.isfinite(disparity).all()):
        raise ValueError(f"sample {sample_id}: the disparity map holds NaN or inf values")


# --- 3. alignment --------------------------------------------------------------------------------


def log_depth_and_disparity(values: Tensor, space: PredictionSpace | str) -> tuple[Tensor, Tensor]:
    """The log-depth (for ``SCALE``) and disparity (for ``SCALE_SHIFT``) a prediction in
    ``space`` stands for (a ``disparity`` map needs some positive values, as
    :func:`check_prediction` ensures)."""
    space = PredictionSpace(space)
    if space is PredictionSpace.LOG_DEPTH:
        return values, log_depth_to_disparity(values)
    if space is PredictionSpace.LOG_DISPARITY:
        return -values, log_depth_to_disparity(-values)
    if space is PredictionSpace.DEPTH:
        # eps=0: check_prediction guarantees depth > 0 everywhere, so nothing is masked.
        return depth_to_log_depth(values, eps=0.0), depth_to_disparity(values, eps=0.0)
    # Disparity: the scale alignment needs a log (log depth = -log disparity); pixels at <= 0
    # count as the farthest positive disparity of the map (SCALE_SHIFT, the default alignment
    # for disparity, uses the values as they are).
    floor = values[values > 0].min()
    return disparity_to_log_depth(values.clamp(min=float(floor))), values


def log_median_shift(log_depth_pred: Tensor, depth_gt: Tensor, valid: Tensor) -> Tensor:
    """``t = median(log d* - l)`` over valid pixels per image, ``[B]``: the value of
    ``gp2.geometry.align_log_median`` (the lower median), by selection instead of a full sort
    (a 640x480 sort costs more than the rest of the evaluation)."""
    ok = valid & (depth_gt > 0)
    residual = torch.log(torch.where(ok, depth_gt, 1.0)) - log_depth_pred
    # Invalid pixels go to +inf, above every valid one: the k-th smallest is then the median.
    flat = torch.where(ok, residual, float("inf")).flatten(1)
    counts = ok.flatten(1).sum(dim=1).tolist()
    shifts = [
        row.kthvalue((n - 1) // 2 + 1).values if n else row.new_zeros(())
        for row, n in zip(flat, counts)
    ]
    return torch.stack(shifts)


def align_scale(log_depth_pred: Tensor, depth_gt: Tensor, valid: Tensor) -> Tensor:
    """Scale-only alignment in log space: ``exp(l + median(log d* - l))``, ``[B,1,H,W]``."""
    shift = log_median_shift(log_depth_pred, depth_gt, valid)
    return torch.exp(log_depth_pred + shift.view(-1, 1, 1, 1))


def align_scale_shift(
    disparity_pred: Tensor, depth_gt: Tensor, valid: Tensor, depth_cap: float
) -> Tensor:
    """MiDaS alignment: least squares in disparity, floor at ``1/cap``, invert -> depth."""
    return align_disparity_to_depth(disparity_pred, depth_gt, valid, depth_cap)


def align_framed(
    values: Tensor, space: PredictionSpace | str, sample: Sample, protocol: Protocol
) -> ScoredSample:
    """Both alignments of a framed prediction (``[1,1,H,W]`` from :func:`frame_prediction`) to
    its sample's GT, on the prediction's device: the scale one from the map resized in its own
    space, the scale-and-shift one from the disparity resized in disparity."""
    framed_disparity = getattr(values, "disparity", None)
    values = values.as_subclass(Tensor)
    device = values.device
    depth_gt = sample["target"][None].float().to(device)
    valid = valid_mask(depth_gt, sample["mask"][None].to(device), protocol)
    log_depth, disparity = log_depth_and_disparity(values, space)
    if framed_disparity is not None:
        disparity = framed_disparity.as_subclass(Tensor).to(device)
    aligned = {
        Alignment.SCALE: align_scale(log_depth, depth_gt, valid),
        Alignment.SCALE_SHIFT: align_scale_shift(disparity, depth_gt, valid, protocol.depth_cap),
    }
    return ScoredSample(sample, protocol, valid, aligned, depth_gt, disparity)


def align_prediction(
    prediction: Tensor,
    space: PredictionSpace | str,
    sample: Sample,
    protocol: Protocol,
    frame: Frame = Frame.SAMPLE,
) -> tuple[dict[Alignment, Tensor], Tensor, Tensor]:
    """Both alignments of one prediction (any resolution, in ``space``, framing ``frame``) to
    its (border-cropped) sample's GT: ``({Alignment.SCALE: depth, Alignment.SCALE_SHIFT:
    depth}, depth_gt, valid)``, all ``[1,1,H,W]`` on the prediction's device."""
    scored = align_framed(
        frame_prediction(prediction, space, sample, frame), space, sample, protocol
    )
    return scored.aligned, scored.depth_gt, scored.valid


# --- 4. the row ----------------------------------------------------------------------------------


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


# Columns summarised by their median over images, not their mean: costs with a heavy tail.
MEDIAN_COLUMNS = ("shift_cost",)


def shift_cost_row(scored: ScoredSample) -> dict[str, float | None]:
    """``shift_cost`` (:func:`gp2.evaluation.metrics.shift_cost`) of the prediction's own
    disparity against the true one, on the valid pixels: what the unknown disparity shift
    costs it, 0 for a geometry-preserving prediction. Summarised as a median over images."""
    disparity_gt = depth_to_disparity(scored.depth_gt, scored.valid)
    value = shift_cost(scored.disparity, disparity_gt, scored.valid)[0]
    return {"shift_cost": _finite_or_none(float(value))}


def right_angle_row(scored: ScoredSample) -> dict[str, float | None]:
    """``scale_right_angle_err_deg`` (:func:`gp2.evaluation.planarity.right_angle_error`) of the
    scale-aligned prediction; None without ``plane_id`` / ``normals`` / ``intrinsics``, or with
    fewer than two perpendicular true planes."""
    sample = scored.sample
    needed = (sample.get(key) for key in ("plane_id", "normals", "intrinsics"))
    if any(value is None for value in needed):
        return {"scale_right_angle_err_deg": None}
    device = scored.valid.device
    value = right_angle_error(
        scored.aligned[Alignment.SCALE][0, 0],
        sample["intrinsics"].to(device),
        sample["plane_id"][0].to(device),
        scored.valid[0, 0],
        sample["normals"].to(device),
    )
    return {"scale_right_angle_err_deg": _finite_or_none(value)}


def planarity_row(scored: ScoredSample) -> dict[str, float | None]:
    """Opt-in hook: ``scale_planarity`` and ``scale_normal_err_deg``
    (:func:`gp2.evaluation.planarity.planarity_error`) of the scale-aligned prediction; None
    without ``plane_id`` / ``intrinsics``."""
    sample = scored.sample
    if sample.get("plane_id") is None or sample.get("intrinsics") is None:
        return {"scale_planarity": None, "scale_normal_err_deg": None}
    device = scored.valid.device
    normals = sample.get("normals")
    planes = planarity_error(
        scored.aligned[Alignment.SCALE][0, 0],
        sample["intrinsics"].to(device),
        sample["plane_id"][0].to(device),
        scored.valid[0, 0],
        None if normals is None else normals.to(device),
    )
    return {f"{Alignment.SCALE.value}_{key}": value for key, value in planes.items()}


# Computed for every sample (None where the sample lacks what a metric needs).
BUILTIN_ROW_HOOKS: tuple[RowHook, ...] = (shift_cost_row, right_angle_row)


def _point_values(
    alignment: Alignment, depth_pred: Tensor, scored: ScoredSample
) -> dict[str, Tensor]:
    intrinsics = scored.sample.get("intrinsics")
    if intrinsics is None:
        raise ValueError(
            f"sample {scored.sample['id']}: protocol scores point clouds but the sample has no "
            "intrinsics"
        )
    depth_gt, valid = scored.depth_gt, scored.valid
    k = intrinsics.to(depth_gt.device, torch.float32)[None]
    points_pred = unproject(torch.where(valid, depth_pred, 0.0), k)
    points_gt = unproject(torch.where(valid, depth_gt, 0.0), k)
    return {
        f"{alignment.value}_{name}": METRICS.get(name)(points_pred, points_gt, valid)[0]
        for name in POINT_METRICS
    }


def score_aligned(scored: ScoredSample, row_hooks: Sequence[RowHook] = ()) -> dict[str, Any]:
    """One CSV row: ``id``, ``num_valid``, ``<alignment>_<metric>`` for both alignments, then
    the columns of the built-in row hooks and of ``row_hooks`` (a repeated column is an
    error)."""
    values: dict[str, Tensor] = {}
    for alignment, depth_pred in scored.aligned.items():
        for name, value in depth_metrics(depth_pred, scored.depth_gt, scored.valid).items():
            values[f"{alignment.value}_{name}"] = value[0]
        if scored.protocol.points:
            values.update(_point_values(alignment, depth_pred, scored))
    # One device-to-host copy for the whole row (a GPU sync per metric would cost more).
    stacked = [num_valid(scored.valid)[0], *values.values()]
    numbers = torch.stack([v.to(torch.float64) for v in stacked]).tolist()
    row: dict[str, Any] = {"id": scored.sample["id"], "num_valid": int(numbers[0])}
    row.update(zip(values, numbers[1:]))
    for hook in (*BUILTIN_ROW_HOOKS, *row_hooks):
        columns = hook(scored)
        repeated = set(columns) & set(row)
        if repeated:
            raise ValueError(f"row hook {hook!r} returns columns the row has: {sorted(repeated)}")
        row.update(columns)
    return row


def score_prediction(
    prediction: Tensor,
    space: PredictionSpace | str,
    sample: Sample,
    protocol: Protocol,
    row_hooks: Sequence[RowHook] = (),
    frame: Frame = Frame.SAMPLE,
) -> dict[str, Any]:
    """The row of one prediction (any resolution, in ``space``, framing ``frame``) of one
    prepared sample: :func:`frame_prediction`, :func:`align_framed`, :func:`score_aligned`."""
    values = frame_prediction(prediction, space, sample, frame)
    return score_aligned(align_framed(values, space, sample, protocol), row_hooks)


# --- ordinal ground truth (DIW) ------------------------------------------------------------------


def ordinal_row(values: Tensor, space: PredictionSpace | str, sample: Sample) -> dict[str, Any]:
    """The row of one framed prediction (from :func:`frame_prediction`) of a sample with ordinal
    GT (``sample["ordinal"]``, ``[N,5]``, see ``gp2.evaluation.metrics.PAIR_FIELDS``):
    ``<alignment>_whdr``, the fraction of its pairs ordered wrongly. Both alignments keep the
    order, so ``scale`` reads the map resized in its own space (the official UTS path, on
    log-disparity), ``scale_shift`` the disparity resized in disparity (the UTSS path)."""
    framed_disparity = getattr(values, "disparity", None)
    values = values.as_subclass(Tensor)
    log_depth, disparity = log_depth_and_disparity(values, space)
    if framed_disparity is not None:
        disparity = framed_disparity.as_subclass(Tensor)
    pairs = sample["ordinal"]
    per_alignment = {Alignment.SCALE: -log_depth, Alignment.SCALE_SHIFT: disparity}
    row: dict[str, Any] = {"id": sample["id"], "num_valid": int(pairs.reshape(-1, 5).shape[0])}
    for alignment, nearer_is_larger in per_alignment.items():
        errors = ordinal_errors(nearer_is_larger, pairs)
        row[f"{alignment.value}_whdr"] = float(errors.mean())
    return row
