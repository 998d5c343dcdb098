"""Score a model, or saved predictions of any method, under a benchmark protocol.

One path after the forward pass: each prediction (any resolution, in a declared ``space``) is
resized bilinearly to the full GT resolution *in that space* (log space for a log-depth model,
as the official GP² code), aligned both ways (UTS and UTSS) and scored per image; a dataset's
numbers are means over images (see ``gp2.evaluation.metrics``).

Inference (DESIGN.md §5): the border-cropped RGB image is resized with cv2 bilinear so that its
shorter side is ``short_side`` (384), each side rounded to a multiple of 32.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor
from tqdm import tqdm

from gp2.data.io import SampleReadError, read_pfm, read_png_uint16
from gp2.evaluation.metrics import (
    DEPTH_METRICS,
    MIN_VALID_PIXELS,
    POINT_METRICS,
    depth_metrics,
    mean_over_images,
)
from gp2.evaluation.protocols import (
    ALIGNMENTS,
    DEFAULT_ALIGNMENT,
    Protocol,
    align_uts,
    align_utss,
    crop_border,
    crop_sample,
    protocol_for,
    valid_mask,
)
from gp2.geometry import num_valid, unproject
from gp2.registry import METRICS

PREDICTION_SPACES = ("log_depth", "depth", "disparity", "log_disparity")
# A prediction whose aspect ratio differs more than this (plus what rounding its sides to a
# multiple of 32 can do) from the GT's is the wrong image, or transposed.
ASPECT_TOLERANCE = 0.1
Predictor = Callable[[list[dict[str, Any]]], list[Tensor]]


# --- inference ---------------------------------------------------------------------------------


def network_input_size(height: int, width: int, short_side: int = 384, multiple: int = 32):
    """``(h, w)`` of the network input: shorter side -> ``short_side``, sides rounded to the
    nearest multiple of ``multiple`` (at least one multiple); squares become short x short."""
    scale = short_side / min(height, width)

    def snap(x: float) -> int:
        return max(multiple, int(math.floor(x * scale / multiple + 0.5)) * multiple)

    return snap(height), snap(width)


def resize_image(image: Tensor, size: tuple[int, int]) -> Tensor:
    """RGB ``[3,H,W]`` in [0,1] -> ``[3,h,w]`` with cv2 bilinear, as the official eval."""
    if tuple(image.shape[-2:]) == tuple(size):
        return image
    array = image.permute(1, 2, 0).cpu().numpy()
    resized = cv2.resize(array, (size[1], size[0]), interpolation=cv2.INTER_LINEAR)
    return torch.from_numpy(np.ascontiguousarray(resized)).permute(2, 0, 1)


def model_predictor(
    model: torch.nn.Module, device: str = "cpu", short_side: int = 384
) -> Predictor:
    """A predictor running ``model`` (``forward(image [B,3,h,w]) -> [B,1,h,w]`` in its
    ``output_space``) at network resolution and upsampling its output bilinearly (in that space:
    log-depth for gp2 models) to each sample's GT size; samples of one size share a forward."""

    def predict(samples: list[dict[str, Any]]) -> list[Tensor]:
        sizes = [network_input_size(*s["image"].shape[-2:], short_side=short_side) for s in samples]
        images = [resize_image(s["image"], size) for s, size in zip(samples, sizes)]
        groups = [images] if len(set(sizes)) == 1 else [[image] for image in images]
        outputs: list[Tensor] = []
        with torch.inference_mode():
            for group in groups:
                batch = torch.stack(group).to(device=device, dtype=torch.float32)
                outputs.extend(model(batch).float())
        return [
            resize_prediction(out, tuple(s["target"].shape[-2:]))[0]
            for out, s in zip(outputs, samples)
        ]

    return predict


# --- saved predictions ---------------------------------------------------------------------

PREDICTION_SUFFIXES = (".npy", ".pfm", ".png")


def read_prediction_file(path: Path) -> Tensor:
    """One saved prediction map as float32 ``[H,W]``: ``.npy``, ``.pfm`` or 16-bit ``.png``."""
    if path.suffix == ".npy":
        array = np.load(path, allow_pickle=False)
    elif path.suffix == ".pfm":
        array = read_pfm(path)
    elif path.suffix == ".png":
        array = read_png_uint16(path)
    else:
        raise ValueError(f"{path}: unsupported prediction format; use {PREDICTION_SUFFIXES}")
    return torch.from_numpy(np.ascontiguousarray(array, dtype=np.float32))


def find_prediction_file(directory: Path, dataset: str, sample_id: str) -> Path:
    """``directory/<dataset>/<id>`` with the first suffix found; an error naming the sample."""
    base = Path(directory) / dataset / sample_id
    for suffix in PREDICTION_SUFFIXES:
        if base.with_name(base.name + suffix).is_file():
            return base.with_name(base.name + suffix)
    raise FileNotFoundError(
        f"sample {dataset}/{sample_id}: no prediction file {base}"
        f"{{{','.join(PREDICTION_SUFFIXES)}}}; every sample of the split needs one"
    )


def frame_prediction(values: Tensor, space: str, sample: dict[str, Any]) -> Tensor:
    """A saved prediction in the frame of the (border-cropped) ``sample``.

    Saved maps are taken to frame the dataset's image as served (uncropped), at any resolution:
    they are resized to that size (in their own ``space``) and cropped like the GT. A map that
    already has the cropped GT size is used as it is (what ``save_predictions`` writes).
    """
    crop = sample.get("border_crop", 0)
    cropped_size = tuple(sample["target"].shape[-2:])
    if crop == 0 or tuple(values.shape[-2:]) == cropped_size:
        return values
    check_prediction(values, space, sample["uncropped_size"], sample["id"])
    full = resize_prediction(values, sample["uncropped_size"])
    return crop_border(full, crop)[0]


def file_predictor(directory: str | Path, dataset: str, space: str) -> Predictor:
    """A predictor reading ``directory/<dataset>/<id>.{npy,pfm,png}`` for each sample."""

    def predict(samples: list[dict[str, Any]]) -> list[Tensor]:
        out = []
        for sample in samples:
            path = find_prediction_file(Path(directory), dataset, sample["id"])
            try:
                values = read_prediction_file(path)
            except (OSError, ValueError, SampleReadError) as err:
                raise ValueError(
                    f"sample {dataset}/{sample['id']}: cannot read {path}: {err}"
                ) from err
            out.append(frame_prediction(values.squeeze(), space, sample))
        return out

    return predict


def saving_predictor(predictor: Predictor, directory: str | Path, dataset: str) -> Predictor:
    """Wrap ``predictor`` to also save each prediction, resized to the cropped GT, as
    ``directory/<dataset>/<id>.npy`` (float32), so that ``file_predictor`` reproduces the run."""

    def predict(samples: list[dict[str, Any]]) -> list[Tensor]:
        outputs = predictor(samples)
        folder = Path(directory) / dataset
        folder.mkdir(parents=True, exist_ok=True)
        for sample, values in zip(samples, outputs):
            full = resize_prediction(values, tuple(sample["target"].shape[-2:]))[0, 0]
            tmp = folder / f".{sample['id']}.npy.tmp"
            with open(tmp, "wb") as handle:
                np.save(handle, full.cpu().numpy().astype(np.float32))
            os.replace(tmp, folder / f"{sample['id']}.npy")
        return outputs

    return predict


# --- one prediction -> one row -----------------------------------------------------------------


def resize_prediction(values: Tensor, size: tuple[int, int]) -> Tensor:
    """``[h,w]``/``[1,h,w]``/``[1,1,h,w]`` -> ``[1,1,H,W]``, bilinear (align_corners=False)."""
    values = values.reshape(1, 1, *values.shape[-2:]).float()
    if tuple(values.shape[-2:]) == tuple(size):
        return values
    return F.interpolate(values, size=size, mode="bilinear", align_corners=False)


def check_prediction(values: Tensor, space: str, gt_size: tuple[int, int], sample_id: str) -> None:
    """Raise ``ValueError`` naming the sample when a prediction cannot be in ``space`` or does not
    have the GT's aspect ratio."""
    if space not in PREDICTION_SPACES:
        raise ValueError(f"unknown prediction space {space!r}; use one of {PREDICTION_SPACES}")
    squeezed = values.squeeze()
    if squeezed.ndim != 2:
        raise ValueError(
            f"sample {sample_id}: prediction must be one map [H,W], got {tuple(values.shape)}"
        )
    height, width = squeezed.shape
    aspect, gt_aspect = width / height, gt_size[1] / gt_size[0]
    if abs(aspect / gt_aspect - 1.0) > ASPECT_TOLERANCE + 16 / min(height, width):
        raise ValueError(
            f"sample {sample_id}: prediction is {height}x{width} but the GT is "
            f"{gt_size[0]}x{gt_size[1]} (aspect {aspect:.3f} vs {gt_aspect:.3f}): "
            "wrong file, or transposed?"
        )
    if not bool(torch.isfinite(squeezed).all()):
        raise ValueError(f"sample {sample_id}: prediction holds NaN or inf values")
    positive = float((squeezed > 0).float().mean())
    # Depth must be positive everywhere; an affine-invariant disparity (MiDaS, DPT) may dip to
    # <= 0 where it is far, but a map mostly <= 0 is log values or the wrong sign.
    if (space == "depth" and positive < 1.0) or (space == "disparity" and positive < 0.5):
        raise ValueError(
            f"sample {sample_id}: a {space} prediction must be > 0 "
            f"{'everywhere' if space == 'depth' else 'at most pixels'}, but {100 * positive:.1f} % "
            f"are (minimum {float(squeezed.min()):.4g}). Log values? Pass the right --space "
            f"(one of {', '.join(PREDICTION_SPACES)})."
        )


def log_depth_and_disparity(values: Tensor, space: str) -> tuple[Tensor, Tensor]:
    """The log-depth (for UTS) and disparity (for UTSS) a prediction in ``space`` stands for
    (a ``disparity`` map needs some positive values, as :func:`check_prediction` ensures)."""
    if space == "log_depth":
        return values, torch.exp(-values)
    if space == "log_disparity":
        return -values, torch.exp(values)
    if space == "depth":
        return torch.log(values), 1.0 / values
    if space == "disparity":
        # UTS needs a log: pixels at <= 0 count as the farthest positive disparity of the map
        # (UTSS, the default alignment for disparity, uses the values as they are).
        floor = values[values > 0].min()
        return -torch.log(values.clamp(min=float(floor))), values
    raise ValueError(f"unknown prediction space {space!r}; use one of {PREDICTION_SPACES}")


def align_prediction(
    prediction: Tensor, space: str, sample: dict[str, Any], protocol: Protocol
) -> tuple[dict[str, Tensor], Tensor, Tensor]:
    """Both alignments of one prediction to its (border-cropped) sample's GT.

    ``prediction`` (any resolution, in ``space``) frames the same view as the sample and is
    resized to the GT here. Returns ``({"uts": depth, "utss": depth}, depth_gt, valid)``, all
    ``[1,1,H,W]`` on the prediction's device, depths in the GT's unit (metres).
    """
    device = prediction.device
    depth_gt = sample["target"][None].float().to(device)
    mask = sample["mask"][None].to(device)
    check_prediction(prediction, space, tuple(depth_gt.shape[-2:]), sample["id"])
    values = resize_prediction(prediction, tuple(depth_gt.shape[-2:]))
    valid = valid_mask(depth_gt, mask, protocol)
    log_depth, disparity = log_depth_and_disparity(values, space)
    aligned = {
        "uts": align_uts(log_depth, depth_gt, valid),
        "utss": align_utss(disparity, depth_gt, valid, protocol.depth_cap),
    }
    return aligned, depth_gt, valid


def score_prediction(
    prediction: Tensor, space: str, sample: dict[str, Any], protocol: Protocol
) -> dict[str, Any]:
    """One CSV row: ``id``, ``num_valid`` and ``<alignment>_<metric>`` for both alignments
    (see :func:`align_prediction` for what ``prediction`` and ``sample`` are)."""
    aligned, depth_gt, valid = align_prediction(prediction, space, sample, protocol)
    values: dict[str, Tensor] = {}
    for alignment, depth_pred in aligned.items():
        for name, value in depth_metrics(depth_pred, depth_gt, valid).items():
            values[f"{alignment}_{name}"] = value[0]
        if protocol.points:
            values.update(_point_values(alignment, depth_pred, depth_gt, valid, sample))
    # One device-to-host copy for the whole row (a GPU sync per metric would cost more).
    stacked = [num_valid(valid)[0], *values.values()]
    numbers = torch.stack([v.to(torch.float64) for v in stacked]).tolist()
    row: dict[str, Any] = {"id": sample["id"], "num_valid": int(numbers[0])}
    row.update(zip(values, numbers[1:]))
    return row


def _point_values(alignment, depth_pred, depth_gt, valid, sample) -> dict[str, Tensor]:
    intrinsics = sample.get("intrinsics")
    if intrinsics is None:
        raise ValueError(
            f"sample {sample['id']}: protocol scores point clouds but the sample has no intrinsics"
        )
    k = intrinsics.to(depth_gt.device, torch.float32)[None]
    points_pred = unproject(torch.where(valid, depth_pred, 0.0), k)
    points_gt = unproject(torch.where(valid, depth_gt, 0.0), k)
    return {
        f"{alignment}_{name}": METRICS.get(name)(points_pred, points_gt, valid)[0]
        for name in POINT_METRICS
    }


# --- datasets ----------------------------------------------------------------------------------


def prepare_sample(sample: dict[str, Any], protocol: Protocol) -> dict[str, Any]:
    """Check the GT is depth, crop the border, and remember the uncropped frame."""
    if sample.get("target_kind", "depth") != "depth":
        raise ValueError(
            f"sample {sample.get('id')}: evaluation needs depth GT, the dataset serves "
            f"{sample.get('target_kind')} (build it with supervision='metric')"
        )
    cropped = crop_sample(sample, protocol.border_crop)
    cropped["uncropped_size"] = tuple(sample["target"].shape[-2:])
    cropped["border_crop"] = protocol.border_crop
    return cropped


def score_rows(
    dataset: Sequence[dict[str, Any]],
    predictor: Predictor,
    space: str,
    protocol: Protocol,
    *,
    device: str = "cpu",
    batch_size: int = 1,
    progress: bool = True,
    max_samples: int | None = None,
) -> list[dict[str, Any]]:
    """Per-sample rows for the first ``max_samples`` (default all) samples of ``dataset``."""
    total = len(dataset) if max_samples is None else min(max_samples, len(dataset))
    rows: list[dict[str, Any]] = []
    name = getattr(dataset, "name", protocol.name)
    with tqdm(total=total, desc=f"eval {name}", unit="img", disable=not progress) as bar:
        for start in range(0, total, batch_size):
            samples = [
                prepare_sample(dataset[i], protocol)
                for i in range(start, min(start + batch_size, total))
            ]
            for sample, prediction in zip(samples, predictor(samples), strict=True):
                rows.append(score_prediction(prediction.to(device), space, sample, protocol))
            bar.update(len(samples))
    return rows


def summarize(rows: list[dict[str, Any]], protocol: Protocol, space: str) -> dict[str, Any]:
    """``{"uts": {metric: mean}, "utss": {...}, "num_samples": n, ...}`` from per-sample rows."""
    names = DEPTH_METRICS + (POINT_METRICS if protocol.points else ())
    counts = [row["num_valid"] for row in rows]
    summary: dict[str, Any] = {
        alignment: {
            name: mean_over_images([r[f"{alignment}_{name}"] for r in rows], counts)
            for name in names
        }
        for alignment in ALIGNMENTS
    }
    summary["num_samples"] = len(rows)
    summary["num_scored"] = sum(1 for r in rows if r["num_valid"] > MIN_VALID_PIXELS)
    summary["default_alignment"] = DEFAULT_ALIGNMENT[space]
    summary["headline"] = protocol.headline
    return summary


def evaluate_predictions(
    dataset: Sequence[dict[str, Any]],
    predictor: Predictor,
    space: str,
    protocol: str | Protocol | None = None,
    *,
    device: str = "cpu",
    batch_size: int = 1,
    progress: bool = True,
    max_samples: int | None = None,
    return_rows: bool = False,
) -> dict[str, Any]:
    """Score what ``predictor(samples) -> [prediction [1,h,w] in space]`` returns for each
    (border-cropped) sample; the summary gets ``"rows"`` too when ``return_rows``."""
    protocol = protocol_for(dataset, protocol)
    rows = score_rows(
        dataset,
        predictor,
        space,
        protocol,
        device=device,
        batch_size=batch_size,
        progress=progress,
        max_samples=max_samples,
    )
    summary = summarize(rows, protocol, space)
    if return_rows:
        summary["rows"] = rows
    return summary


def evaluate_model(
    model: torch.nn.Module,
    dataset: Sequence[dict[str, Any]],
    protocol: str | Protocol | None = None,
    *,
    device: str = "cpu",
    batch_size: int = 1,
    progress: bool = True,
    max_samples: int | None = None,
    short_side: int = 384,
    return_rows: bool = False,
) -> dict[str, Any]:
    """Run ``model`` on ``dataset`` and score it under ``protocol`` (default: the dataset's).

    Returns ``{"uts": {metric: v}, "utss": {metric: v}, "num_samples": n, ...}``; the model is put
    in eval mode for the run and its training mode restored afterwards.
    """
    space = getattr(model, "output_space", "log_depth")
    was_training = model.training
    model.eval()
    try:
        return evaluate_predictions(
            dataset,
            model_predictor(model, device, short_side),
            space,
            protocol,
            device=device,
            batch_size=batch_size,
            progress=progress,
            max_samples=max_samples,
            return_rows=return_rows,
        )
    finally:
        model.train(was_training)


# --- where datasets and models come from (scripts/eval.py, scripts/visualize.py) ---------------


def open_eval_dataset(
    name: str,
    root: str | Path | None = None,
    split: str | None = None,
    *,
    allow_partial: bool = False,
    manifest_dir: str | Path | None = None,
    **options: Any,
) -> tuple[Any, str | None]:
    """The evaluation dataset ``name`` over ``root``, checked to be complete.

    An incomplete split (the adapter's ``missing_report``: found vs expected, missing files)
    raises ``FileNotFoundError`` unless ``allow_partial``, which returns its description as the
    ``note`` to record. Without a manifest, one is made from a scan of ``root`` into
    ``manifest_dir``. ``synthetic`` without a root renders its procedural split (``options``:
    ``num``, ``size``, ...). Returns ``(dataset, note)``.
    """
    from gp2.data import build_dataset
    from gp2.data.manifest import resolve_manifest, write_manifest
    from gp2.evaluation.protocols import get_protocol
    from gp2.registry import DATASETS

    split = split or get_protocol(name).split
    if root is None:
        if name != "synthetic":
            raise ValueError(f"dataset {name!r} needs its folder: pass --root {name}=DIR")
        return build_dataset(name, root=None, split=split, **options), None
    adapter = DATASETS.get(name)
    if not hasattr(adapter, "missing_report"):  # e.g. synthetic written by make_synthetic.py
        return build_dataset(name, root, split, **options), None
    report = adapter.missing_report(root, split)
    if not report.complete and not allow_partial:
        raise FileNotFoundError(
            f"incomplete download: {report}. Complete it, or pass --allow-partial to score "
            f"only the samples found (the summary then records it)."
        )
    note = None if report.complete else str(report)
    try:
        manifest = resolve_manifest(name, split, root)
    except FileNotFoundError:
        if manifest_dir is None:
            raise
        rows = adapter.scan(Path(root), split)
        if not rows:
            raise FileNotFoundError(f"found no {name}/{split} samples under {root}") from None
        path = Path(manifest_dir) / name / f"{split}.txt"
        manifest = write_manifest(path, name, split, adapter.columns, rows, root=str(root))
    return build_dataset(name, root, split, manifest=manifest, **options), note


def load_eval_model(
    checkpoint: str | Path | None = None,
    model_name: str | None = None,
    weights: str | Path | None = None,
    device: str = "cpu",
) -> torch.nn.Module:
    """A model in eval mode from a gp2 ``checkpoint``, or ``model_name`` + ``weights`` (a gp2
    checkpoint or a bare state dict of that model)."""
    from gp2.models import build_model, describe_mismatch, load_model

    if checkpoint is not None:
        return load_model(checkpoint).to(device).eval()
    if model_name is None or weights is None:
        raise ValueError("give a checkpoint, or a model name with its weights")
    if not Path(weights).is_file():
        raise FileNotFoundError(f"weights {weights} do not exist")
    model = build_model(model_name)
    loaded = torch.load(weights, map_location="cpu", weights_only=True)
    state = loaded["model"] if isinstance(loaded, dict) and "model" in loaded else loaded
    problems = describe_mismatch(model.state_dict(), state)
    if problems:
        raise ValueError(f"weights {weights} do not fit model {model_name!r}: {problems}")
    model.load_state_dict(state)
    return model.to(device).eval()
