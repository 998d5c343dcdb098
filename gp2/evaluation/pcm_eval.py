"""Focal and shift recovery of a PCM on scenes with known depth and intrinsics (docs/design.md §6).

Each held-out scene plays an affine-invariant depth prediction that is right up to its scale and
shift: the input is ``s d`` (true z-depth ``d``), with ``s`` drawn as in training
(:func:`gp2.models.pcm.pcm_training_pair`, so the official normalisation of ``s d`` needs a known
shift ``Delta*``, drawn uniformly in the shift range), each scene from its own seed. The PCM runs
the official chain (:meth:`gp2.models.pcm.PCM.recover`: 60° start, focal, shift, focal) and is
scored by:

- ``focal_rel_err`` = ``|f_hat - f| / f`` (``f`` = the true ``K[0,0]``);
- ``shift_err`` = ``|Delta_hat - Delta*|``, in normalised-depth units (the official ones:
  the 98th percentile of the normalised depth is 1);
- ``point_rmse``: the cloud of the recovered depth ``n - Delta_hat`` unprojected with a focal
  ``f'`` (fx = fy = f', the scene's true principal point), scaled by the least-squares factor
  ``c = sum <p, p*> / sum <p, p>`` onto the true cloud ``p*`` (the true depth with the true
  ``K``), then ``sqrt(mean ||c p - p*||^2 / mean ||p*||^2)`` over the valid pixels: the pointwise
  RMSE relative to the RMS distance of the true points from the camera. It lies in [0, 1] (the
  best scale does at least as well as ``c = 0``; it is the sine of the angle between the two
  clouds as vectors), so rooms and streets weigh alike and no scale is ever chosen by hand.

Sections (rows) of the result: ``pcm`` (``f' = f_hat``); with a :class:`ConstantBaseline`
fitted on the training scenes (:func:`fit_constant_baseline`: no information from the image),
``best_constant_focal`` (the PCM's shift-corrected depth, ``f'`` the constant that minimises the
mean relative focal error over the training scenes) and ``constant_focal_and_shift`` (that focal
and the training scenes' median shift); ``fixed_60deg`` (the PCM's depth, ``f'`` of a 60°
vertical field of view, the chain's own starting guess); ``true_intrinsics`` (the PCM's depth,
``f' = f``: what is left is the shift's error alone); ``no_recovery`` (60° and no shift
correction, the normalised depth as it is). The metric functions are pure.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import Dataset
from tqdm.auto import tqdm

from gp2.evaluation.statistics import paired_difference
from gp2.geometry import unproject
from gp2.models.pcm import (
    MIN_SHIFTED_DEPTH,
    PCM,
    fov_focal_px,
    normalize_depth,
    pcm_training_pair,
)

__all__ = ["paired_difference"]  # re-exported: the PCM comparisons use it

PCM_METRICS = ("focal_rel_err", "shift_err", "point_rmse")
# Base seed of the held-out scenes' perturbations (scene i uses PCM_EVAL_SEED + i).
PCM_EVAL_SEED = 1_000_003


def focal_relative_error(focal_px: Tensor, true_focal_px: Tensor) -> Tensor:
    """``|f_hat - f| / f`` per scene, ``[B]``."""
    return (focal_px - true_focal_px).abs() / true_focal_px


def shift_error(shift: Tensor, true_shift: Tensor) -> Tensor:
    """``|Delta_hat - Delta*|`` per scene, ``[B]`` (normalised-depth units)."""
    return (shift - true_shift).abs()


def with_focal(intrinsics: Tensor, focal_px: Tensor) -> Tensor:
    """``intrinsics`` ``[B,3,3]`` with ``fx = fy = focal_px`` ``[B]`` (principal point kept)."""
    k = intrinsics.clone()
    k[:, 0, 0] = focal_px
    k[:, 1, 1] = focal_px
    return k


def _least_squares_scale(points: Tensor, true_points: Tensor, mask: Tensor) -> Tensor:
    valid = mask[:, 0, ..., None].to(points.dtype)
    dot = (valid * points * true_points).sum((1, 2, 3))
    return dot / (valid * points * points).sum((1, 2, 3)).clamp_min(1e-30)


def align_scale(points: Tensor, true_points: Tensor, mask: Tensor) -> Tensor:
    """``c * points`` with the least-squares ``c`` onto ``true_points`` (``[B,H,W,3]``) over
    ``mask`` ``[B,1,H,W]``: the recovered cloud in the true cloud's units."""
    return _least_squares_scale(points, true_points, mask).view(-1, 1, 1, 1) * points


def scale_aligned_point_rmse(points: Tensor, true_points: Tensor, mask: Tensor) -> Tensor:
    """Point RMSE after the least-squares scale, relative to the RMS norm of the true points,
    ``[B]``.

    ``points``/``true_points`` ``[B,H,W,3]`` (z = depth), ``mask`` bool ``[B,1,H,W]``; see the
    module docstring. float64 inside.
    """
    p, q = points.double(), true_points.double()
    valid = mask[:, 0, ..., None].to(p.dtype)
    squared = (valid * (align_scale(p, q, mask) - q) ** 2).sum((1, 2, 3))
    return (squared / (valid * q * q).sum((1, 2, 3)).clamp_min(1e-30)).sqrt().float()


@dataclasses.dataclass(frozen=True)
class ConstantBaseline:
    """A recovery that ignores the image: one focal (as ``focal_px / height``, so it applies at
    any map size) and one shift (normalised-depth units) for every scene."""

    focal_over_height: float
    shift: float


def best_constant(values: list[float] | np.ndarray, relative: bool) -> float:
    """The constant ``c`` minimising the mean of ``|c - v| / v`` (``relative``) or of
    ``|c - v|`` over ``values``: the (``1/v``-weighted) median, the lowest minimiser."""
    v = np.sort(np.asarray(values, np.float64))
    if v.size == 0 or (relative and (v <= 0).any()):
        raise ValueError("need at least one value, all positive for a relative error")
    weights = 1.0 / v if relative else np.ones_like(v)
    cumulative = np.cumsum(weights)
    return float(v[np.searchsorted(cumulative, 0.5 * cumulative[-1])])


def fit_constant_baseline(
    dataset: Dataset, *, seed: int, max_samples: int | None = None, **ranges: Any
) -> ConstantBaseline:
    """The :class:`ConstantBaseline` of a training set: the focal with the least mean relative
    error over its scenes' true focals, and the median of the shifts their perturbations need
    (scene ``i`` perturbed from ``seed + i``, ``ranges`` as in training)."""
    count = len(dataset) if max_samples is None else min(max_samples, len(dataset))
    ratios, shifts = [], []
    for i in range(count):
        sample = dataset[i]
        depth, mask = sample["target"][None].float(), sample["mask"][None]
        k = torch.as_tensor(sample["intrinsics"]).float()[None]
        ratios.append(float(k[0, 0, 0]) / depth.shape[-2])
        shifts.append(float(scene_pair(depth, k, mask, [seed + i], **ranges)["shift"][0]))
    return ConstantBaseline(best_constant(ratios, relative=True), best_constant(shifts, False))


def recovery_clouds(
    pcm: PCM,
    depth: Tensor,
    intrinsics: Tensor,
    mask: Tensor,
    pair: dict[str, Tensor],
    constant: ConstantBaseline | None = None,
) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
    """The clouds ``[B,H,W,3]`` of each row (``true``, ``pcm``, ``fixed_60deg``,
    ``true_intrinsics``, ``no_recovery``, and with ``constant`` ``best_constant_focal`` and
    ``constant_focal_and_shift``; up to scale but ``true``) and the chain's output, for true
    ``depth`` ``[B,1,H,W]`` (``mask`` its valid pixels), true ``intrinsics`` ``[B,3,3]`` and
    ``pair`` (from :func:`pcm_training_pair` on them: ``depth_scale``, ``shift``)."""
    given = torch.where(mask, depth * pair["depth_scale"].view(-1, 1, 1, 1), 0.0)
    with torch.no_grad():
        recovered = pcm.recover(given)
    fixed = torch.full_like(intrinsics[:, 0, 0], fov_focal_px(depth.shape[-2]))
    shifted = recovered["depth"]
    normalised = normalize_depth(given, mask)
    clouds = {
        "true": unproject(torch.where(mask, depth, 0.0), intrinsics),
        "pcm": unproject(shifted, with_focal(intrinsics, recovered["focal_px"])),
        "fixed_60deg": unproject(shifted, with_focal(intrinsics, fixed)),
        "true_intrinsics": unproject(shifted, intrinsics),
        "no_recovery": unproject(normalised, with_focal(intrinsics, fixed)),
    }
    extra = {"fixed_focal_px": fixed}
    if constant is not None:
        focal = torch.full_like(fixed, constant.focal_over_height * depth.shape[-2])
        moved = (normalised - constant.shift).clamp_min(MIN_SHIFTED_DEPTH)
        constant_depth = torch.where(mask, moved, torch.zeros_like(normalised))
        clouds["best_constant_focal"] = unproject(shifted, with_focal(intrinsics, focal))
        clouds["constant_focal_and_shift"] = unproject(
            constant_depth, with_focal(intrinsics, focal)
        )
        extra.update(constant_focal_px=focal, constant_shift=torch.full_like(fixed, constant.shift))
    return clouds, {**recovered, **extra}


def recovery_metrics(
    pcm: PCM,
    depth: Tensor,
    intrinsics: Tensor,
    mask: Tensor,
    pair: dict[str, Tensor],
    constant: ConstantBaseline | None = None,
) -> dict[str, dict[str, Tensor]]:
    """Per-scene metrics ``{row: {metric: [B]}}`` of ``pcm`` (arguments of
    :func:`recovery_clouds`); the constant rows first when ``constant`` is given."""
    clouds, recovered = recovery_clouds(pcm, depth, intrinsics, mask, pair, constant)
    true_focal = intrinsics[:, 0, 0]
    rmse = {
        name: scale_aligned_point_rmse(cloud, clouds["true"], mask)
        for name, cloud in clouds.items()
        if name != "true"
    }
    rows = {
        "pcm": {
            "focal_rel_err": focal_relative_error(recovered["focal_px"], true_focal),
            "shift_err": shift_error(recovered["shift"], pair["shift"]),
            "point_rmse": rmse["pcm"],
        }
    }
    if constant is not None:
        constant_focal_err = focal_relative_error(recovered["constant_focal_px"], true_focal)
        rows["best_constant_focal"] = {
            "focal_rel_err": constant_focal_err,
            "point_rmse": rmse["best_constant_focal"],
        }
        rows["constant_focal_and_shift"] = {
            "focal_rel_err": constant_focal_err,
            "shift_err": shift_error(recovered["constant_shift"], pair["shift"]),
            "point_rmse": rmse["constant_focal_and_shift"],
        }
    rows.update(
        fixed_60deg={
            "focal_rel_err": focal_relative_error(recovered["fixed_focal_px"], true_focal),
            "point_rmse": rmse["fixed_60deg"],
        },
        true_intrinsics={"point_rmse": rmse["true_intrinsics"]},
        no_recovery={
            "shift_err": shift_error(torch.zeros_like(pair["shift"]), pair["shift"]),
            "point_rmse": rmse["no_recovery"],
        },
    )
    return rows


def scene_pair(
    depth: Tensor, intrinsics: Tensor, mask: Tensor, seeds: list[int], **ranges: Any
) -> dict[str, Tensor]:
    """:func:`pcm_training_pair` of each scene from its own seed (independent of batching)."""
    pairs = [
        pcm_training_pair(
            depth[b : b + 1],
            intrinsics[b : b + 1, 0, 0],
            mask[b : b + 1],
            generator=torch.Generator().manual_seed(seed),
            **ranges,
        )  # fmt: skip
        for b, seed in enumerate(seeds)
    ]
    return {key: torch.cat([p[key] for p in pairs]) for key in pairs[0]}


def evaluate_pcm_on_dataset(
    pcm: PCM,
    dataset: Dataset,
    *,
    device: torch.device | str = "cpu",
    seed: int = PCM_EVAL_SEED,
    max_samples: int | None = None,
    batch_size: int = 16,
    progress: bool = False,
    constant: ConstantBaseline | None = None,
    **ranges: Any,
) -> dict[str, Any]:
    """:func:`recovery_metrics` over the first ``max_samples`` samples of ``dataset`` (each with
    ``target`` depth, ``mask`` and ``intrinsics``); scene ``i`` is perturbed from ``seed + i``;
    ``constant``: the image-free baseline rows (:func:`fit_constant_baseline`).

    Returns ``per_scene`` ``{section: {metric: [values]}}``, ``mean`` and ``std`` of the same
    shape, ``num_scenes``. Leaves ``pcm`` in the mode it found it.
    """
    count = len(dataset) if max_samples is None else min(max_samples, len(dataset))
    was_training = pcm.training
    pcm.eval()
    per_scene: dict[str, dict[str, list[float]]] = {}
    try:
        for start in tqdm(range(0, count, batch_size), disable=not progress, desc="pcm eval"):
            samples = [dataset[i] for i in range(start, min(start + batch_size, count))]
            if any(s.get("intrinsics") is None for s in samples):
                raise ValueError(
                    f"{type(dataset).__name__} serves samples without intrinsics; the PCM is "
                    f"scored on scenes whose focal is known"
                )
            depth = torch.stack([s["target"] for s in samples]).float().to(device)
            mask = torch.stack([s["mask"] for s in samples]).to(device)
            k = torch.stack([torch.as_tensor(s["intrinsics"]) for s in samples]).float().to(device)
            seeds = [seed + i for i in range(start, start + len(samples))]
            pair = scene_pair(depth, k, mask, seeds, **ranges)
            metrics = recovery_metrics(pcm, depth, k, mask, pair, constant)
            for section, values in metrics.items():
                for metric, tensor in values.items():
                    per_scene.setdefault(section, {}).setdefault(metric, []).extend(tensor.tolist())
    finally:
        pcm.train(was_training)

    def reduce(fn) -> dict[str, dict[str, float]]:
        return {s: {m: float(fn(v)) for m, v in values.items()} for s, values in per_scene.items()}

    return {
        "per_scene": per_scene,
        "mean": reduce(np.mean),
        "std": reduce(lambda v: np.std(v, ddof=1) if len(v) > 1 else math.nan),
        "num_scenes": count,
    }
