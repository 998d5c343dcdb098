"""Pictures of evaluated samples (``scripts/visualize.py``): RGB | GT | prediction | error panels,
GT and predicted point clouds as PLY rendered from one view, and the point-cloud module's
recovered clouds on synthetic scenes. Every file is written atomically (``gp2.fileio``)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from gp2.data import build_dataset
from gp2.evaluation.pcm_eval import PCM_EVAL_SEED, align_scale, recovery_clouds, scene_pair
from gp2.evaluation.pointcloud import depth_to_points, render_points, write_ply
from gp2.evaluation.report import colorize_depth, colorize_error, side_by_side, write_png
from gp2.evaluation.scoring import RowHook, ScoredSample, image_on_gt_grid
from gp2.models.pcm import PCM
from gp2.structures import Alignment

GT_QUANTILES = (2.0, 98.0)  # per cent of GT depth: the shared colour range of GT and prediction
PCM_PANEL = 240  # rendered cloud size (pixels); the scenes themselves may be tiny


def draw_sample(sample: dict, depth_pred: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """RGB | GT | prediction | error (``|d - d*| / d*``, 0 to 0.5) panels, BGR uint8; depths
    on one colour scale, the GT's 2-98 % range."""
    depth_gt = sample["target"][0].numpy()
    image = image_on_gt_grid(sample).permute(1, 2, 0).numpy()
    rgb = (255 * image.clip(0, 1) + 0.5).astype(np.uint8)
    lo, hi = np.percentile(depth_gt[valid], GT_QUANTILES) if valid.any() else (None, None)
    error = np.abs(depth_pred - depth_gt) / np.where(valid, depth_gt, 1.0)
    return side_by_side(
        [
            cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
            colorize_depth(depth_gt, valid, lo, hi),
            colorize_depth(depth_pred, None, lo, hi),
            colorize_error(error, valid),
        ]
    )


def write_clouds(
    folder: Path, sample: dict, depth_pred: np.ndarray, valid: np.ndarray, binary: bool
) -> None:
    """``<id>_gt.ply`` and ``<id>_pred.ply`` (the sample's intrinsics) and ``<id>_points.png``:
    both rendered side by side from one view."""
    k = sample["intrinsics"].numpy()
    rgb = image_on_gt_grid(sample).permute(1, 2, 0).numpy()
    gt_points, colors = depth_to_points(sample["target"][0].numpy(), k, valid, rgb)
    pred_points, _ = depth_to_points(depth_pred, k, valid, rgb)
    write_ply(folder / f"{sample['id']}_gt.ply", gt_points, colors, binary=binary)
    write_ply(folder / f"{sample['id']}_pred.ply", pred_points, colors, binary=binary)
    center, extent = _framing(gt_points)
    size = sample["target"].shape[-2:]
    views = [
        render_points(p, colors, size, center=center, extent=extent)
        for p in (gt_points, pred_points)
    ]
    write_png(folder / f"{sample['id']}_points.png", side_by_side([v[:, :, ::-1] for v in views]))


def _framing(points: np.ndarray) -> tuple[np.ndarray, float]:
    """The view's centre (median point) and extent (95th percentile distance from it)."""
    if not len(points):
        return np.zeros(3), 1.0
    center = np.median(points, axis=0)
    return center, float(np.percentile(np.linalg.norm(points - center, axis=1), 95))


def drawing_hook(folder: Path, alignment: Alignment, binary: bool) -> RowHook:
    """A row hook that draws each scored sample (and adds no column): its panels and, with
    intrinsics, its clouds, the prediction aligned to the GT as the protocol does."""

    def draw(scored: ScoredSample) -> dict[str, float | None]:
        sample = scored.sample
        depth_pred = scored.aligned[alignment][0, 0].cpu().numpy()
        valid = scored.valid[0, 0].cpu().numpy()
        write_png(folder / f"{sample['id']}.png", draw_sample(sample, depth_pred, valid))
        if sample.get("intrinsics") is not None:
            write_clouds(folder, sample, depth_pred, valid, binary=binary)
        print(f"wrote {folder / sample['id']}.png")
        return {}

    return draw


def draw_pcm_scenes(
    pcm: PCM, out: Path, num: int, size: tuple[int, int], split: str = "test", root=None
) -> list[Path]:
    """Per held-out synthetic scene, ``out/synthetic/<id>_pcm.png``: the true cloud | the cloud
    ``pcm`` recovers (focal and shift, from the depth perturbed as ``scripts/eval_pcm.py``
    scores it) | the same depth with the 60° guess, the last two scaled onto the true one by
    least squares, all from one oblique view."""
    dataset = build_dataset(
        "synthetic", root, split, num=num, size=tuple(size), seed=0, geometry=False
    )
    written = []
    for i in range(min(num, len(dataset))):
        sample = dataset[i]
        depth, mask = sample["target"][None], sample["mask"][None]
        k = sample["intrinsics"][None].float()
        clouds, recovered = recovery_clouds(
            pcm, depth, k, mask, scene_pair(depth, k, mask, [PCM_EVAL_SEED + i])
        )
        valid = mask[0, 0].numpy()
        colors = (255 * sample["image"].permute(1, 2, 0).numpy()[valid]).astype(np.uint8)
        center, extent = _framing(clouds["true"][0].numpy()[valid])
        labels = {
            "true": f"true f={float(k[0, 0, 0]):.0f}px",
            "pcm": f"pcm f={float(recovered['focal_px'][0]):.0f}px",
            "fixed_60deg": f"fixed_60deg f={float(recovered['fixed_focal_px'][0]):.0f}px",
        }
        panels = []
        for name, label in labels.items():
            cloud = (
                clouds[name] if name == "true" else align_scale(clouds[name], clouds["true"], mask)
            )
            view = render_points(
                cloud[0].numpy()[valid], colors, (PCM_PANEL, PCM_PANEL), center=center,
                extent=extent,
            )  # fmt: skip
            view = np.ascontiguousarray(view[:, :, ::-1])
            cv2.putText(
                view, label, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA
            )
            panels.append(view)
        written.append(
            write_png(out / "synthetic" / f"{sample['id']}_pcm.png", side_by_side(panels))
        )
    return written
