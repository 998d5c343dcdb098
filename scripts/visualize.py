"""Side-by-side pictures (RGB | GT | prediction | error) and PLY point clouds of evaluated samples.

    python scripts/visualize.py --dataset NAME [--root DIR]
        (--checkpoint CKPT | --model NAME --weights W | --predictions DIR --space SPACE)
        --out OUT [--num 4] [--alignment scale|scale_shift] [--ascii]

For each of the first ``--num`` samples, writes ``OUT/<dataset>/<id>.png`` (depth as inverse-depth
colormap on one scale for GT and prediction, error = |d - d*| / d* from 0 to 0.5) and, when the
sample has intrinsics, ``<id>_gt.ply`` / ``<id>_pred.ply`` (x y z red green blue, opens in
MeshLab / Open3D) and ``<id>_points.png`` (both clouds rendered from the same oblique view).
The prediction shown is aligned to the GT as the protocol does (``--alignment``, default scale).

    python scripts/visualize.py --dataset synthetic --pcm-checkpoint PCM --out OUT [--num 4]
        [--size 64 64]

draws, per held-out synthetic scene, ``OUT/synthetic/<id>_pcm.png``: the true cloud | the cloud
the trained PCM recovers (its focal and shift, from the depth up to scale and shift, perturbed
as ``scripts/eval_pcm.py`` scores it) | the same depth with the 60° guess, the last two scaled
onto the true one by least squares, all from one oblique view.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
import torch

from gp2.data import build_dataset
from gp2.evaluation import (
    ALIGNMENTS,
    PREDICTION_SPACES,
    RowHook,
    ScoredSample,
    get_protocol,
    open_eval_dataset,
)
from gp2.evaluation.evaluator import evaluate_predictions
from gp2.evaluation.pcm_eval import PCM_EVAL_SEED, align_scale, recovery_clouds, scene_pair
from gp2.evaluation.pointcloud import depth_to_points, render_points, write_ply
from gp2.evaluation.predictions import file_predictor, model_predictor
from gp2.evaluation.report import colorize_depth, colorize_error, side_by_side, write_png
from gp2.evaluation.scoring import image_on_gt_grid
from gp2.models.io import load_eval_model
from gp2.models.pcm import load_pcm
from gp2.structures import Alignment


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--root", default=None, help="dataset folder (synthetic: optional)")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--checkpoint", type=Path)
    source.add_argument("--model")
    source.add_argument("--predictions", type=Path)
    source.add_argument("--pcm-checkpoint", type=Path, help="a trained PCM (synthetic scenes)")
    parser.add_argument("--size", type=int, nargs=2, default=(64, 64), help="PCM scenes (H W)")
    parser.add_argument("--weights", type=Path)
    parser.add_argument("--space", choices=PREDICTION_SPACES)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--split", default=None)
    parser.add_argument("--num", type=int, default=4, help="samples to draw (the first N)")
    parser.add_argument(
        "--alignment", choices=[a.value for a in ALIGNMENTS], default=Alignment.SCALE.value
    )
    parser.add_argument("--ascii", action="store_true", help="ASCII PLY (default: binary)")
    parser.add_argument("--short-side", type=int, default=384)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = parser.parse_args(argv)
    if args.predictions is not None and args.space is None:
        parser.error("--predictions needs --space")
    if args.model is not None and args.weights is None:
        parser.error("--model needs --weights")
    if args.pcm_checkpoint is not None and args.dataset != "synthetic":
        parser.error("--pcm-checkpoint draws synthetic scenes (their focal is known)")
    return args


def draw_sample(sample: dict, depth_pred: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """RGB | GT | prediction | error panels, BGR uint8."""
    depth_gt = sample["target"][0].numpy()
    image = image_on_gt_grid(sample).permute(1, 2, 0).numpy()
    rgb = (255 * image.clip(0, 1) + 0.5).astype(np.uint8)
    lo, hi = np.percentile(depth_gt[valid], [2, 98]) if valid.any() else (None, None)
    error = np.abs(depth_pred - depth_gt) / np.where(valid, depth_gt, 1.0)
    return side_by_side(
        [
            cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
            colorize_depth(depth_gt, valid, lo, hi),
            colorize_depth(depth_pred, None, lo, hi),
            colorize_error(error, valid),
        ]
    )


def write_clouds(folder: Path, sample: dict, depth_pred, valid, binary: bool) -> None:
    """GT and prediction as PLY, and both rendered side by side from one view."""
    k = sample["intrinsics"].numpy()
    rgb = image_on_gt_grid(sample).permute(1, 2, 0).numpy()
    gt_points, colors = depth_to_points(sample["target"][0].numpy(), k, valid, rgb)
    pred_points, _ = depth_to_points(depth_pred, k, valid, rgb)
    write_ply(folder / f"{sample['id']}_gt.ply", gt_points, colors, binary=binary)
    write_ply(folder / f"{sample['id']}_pred.ply", pred_points, colors, binary=binary)
    center = np.median(gt_points, axis=0) if len(gt_points) else np.zeros(3)
    extent = (
        float(np.percentile(np.linalg.norm(gt_points - center, axis=1), 95))
        if len(gt_points)
        else 1.0
    )
    size = sample["target"].shape[-2:]
    views = [
        render_points(p, colors, size, center=center, extent=extent)
        for p in (gt_points, pred_points)
    ]
    write_png(folder / f"{sample['id']}_points.png", side_by_side([v[:, :, ::-1] for v in views]))


def drawing_hook(folder: Path, alignment: Alignment, binary: bool) -> RowHook:
    """A row hook that draws each scored sample (and adds no column)."""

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


PANEL = 240  # rendered cloud size (pixels); the scenes themselves may be tiny


def draw_pcm_scenes(args: argparse.Namespace) -> None:
    """True | PCM-recovered | 60°-guess clouds of the first ``--num`` held-out scenes."""
    pcm = load_pcm(args.pcm_checkpoint)
    dataset = build_dataset(
        "synthetic", args.root, args.split or "test", num=args.num, size=tuple(args.size),
        seed=0, geometry=False,
    )  # fmt: skip
    for i in range(min(args.num, len(dataset))):
        sample = dataset[i]
        depth, mask = sample["target"][None], sample["mask"][None]
        k = sample["intrinsics"][None].float()
        pair = scene_pair(depth, k, mask, [PCM_EVAL_SEED + i])
        clouds, recovered = recovery_clouds(pcm, depth, k, mask, pair)
        valid = mask[0, 0].numpy()
        colors = (255 * sample["image"].permute(1, 2, 0).numpy()[valid]).astype(np.uint8)
        truth = clouds["true"][0].numpy()[valid]
        center = np.median(truth, axis=0)
        extent = float(np.percentile(np.linalg.norm(truth - center, axis=1), 95))
        focal = {
            "pcm": float(recovered["focal_px"][0]),
            "fixed_60deg": float(recovered["fixed_focal_px"][0]),
        }
        panels = []
        for name in ("true", "pcm", "fixed_60deg"):
            cloud = (
                clouds[name] if name == "true" else align_scale(clouds[name], clouds["true"], mask)
            )
            view = render_points(
                cloud[0].numpy()[valid], colors, (PANEL, PANEL), center=center, extent=extent
            )
            view = np.ascontiguousarray(view[:, :, ::-1])
            label = (
                f"true f={float(k[0, 0, 0]):.0f}px"
                if name == "true"
                else f"{name} f={focal[name]:.0f}px"
            )
            cv2.putText(
                view, label, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA
            )
            panels.append(view)
        path = args.out / "synthetic" / f"{sample['id']}_pcm.png"
        write_png(path, side_by_side(panels))
        print(f"wrote {path}")


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.pcm_checkpoint is not None:
        draw_pcm_scenes(args)
        return 0
    protocol = get_protocol(args.dataset)
    dataset = open_eval_dataset(
        protocol, args.root, args.split, allow_partial=True, manifest_dir=args.out / "manifests"
    ).dataset
    if args.predictions is not None:
        predictor, space = file_predictor(args.predictions, args.dataset), args.space
    else:
        model = load_eval_model(args.checkpoint, args.model, args.weights, args.device)
        predictor = model_predictor(model, args.device, args.short_side)
        space = getattr(model, "output_space", "log_depth")
    hook = drawing_hook(args.out / args.dataset, Alignment(args.alignment), not args.ascii)
    evaluate_predictions(
        dataset, predictor, space, protocol, device=args.device, progress=False,
        max_samples=args.num, row_hooks=[hook],
    )  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
