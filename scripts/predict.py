"""Predict depth for images with any gp2 checkpoint (trained here or converted from a release).

    python scripts/predict.py --checkpoint CKPT --input IMAGE|DIR|"GLOB" --out OUT
        [--space depth|log_depth|disparity|log_disparity]
        [--fov DEG | --focal PX | --focal auto --pcm-checkpoint PCM]
        [--batch-size N] [--device cuda] [--short-side 384] [--fast]

``DIR`` is searched recursively. Per image, under OUT at its path relative to the input folder:
``<name>.npy`` (float32 ``[H,W]`` in ``--space``, at the image's resolution, up to the model's
unknowns: one scale for depth), ``<name>.png`` (the same map as 16-bit PNG, linear from its
minimum to its maximum, both listed in ``OUT/index.json``), ``<name>_vis.png`` (colour, from
the 1 % to the 99 % quantile of depth) and, with ``--fov`` (horizontal, degrees) or ``--focal``
(pixels, of the image as given), ``<name>.ply`` (the point cloud, coloured by the image).
``--focal auto`` estimates the focal from the image alone: the trained point-cloud module
(``--pcm-checkpoint``, a ``task.name=pcm`` run's ``last.pt``) runs the LeReS chain on the
predicted depth (docs/design.md §5) and the PLY is the shift-corrected depth unprojected with
the recovered focal (up to one scale). ``OUT/index.json`` records each image's focal (pixels),
where it came from (``--fov``, ``--focal`` or ``pcm``) and, for ``pcm``, the recovered shift.
``--fast`` runs the library's fast path (:func:`gp2.models.inference.optimize_for_inference`:
same outputs up to ~1e-5 in log-depth); for LeReS it builds a frozen graph per network input size
on first use (~10 s each on CPU), and prints what the fast path cost to build.
"""

from __future__ import annotations

import argparse
import glob
import math
import re
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from gp2.cli import run
from gp2.data.adapters.taskonomy import intrinsics_from_fov
from gp2.data.io import read_image_rgb, write_png_uint16
from gp2.evaluation.pointcloud import depth_to_points, write_ply
from gp2.evaluation.report import colorize_depth
from gp2.fileio import write_json
from gp2.models import predict
from gp2.models.inference import DEFAULT_MAX_PIXELS, frozen_build_seconds, optimize_for_inference
from gp2.models.io import load_eval_model
from gp2.models.pcm import PCM, load_pcm
from gp2.structures import PredictionSpace

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"}
VIS_QUANTILES = (1.0, 99.0)  # per cent, of depth


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--checkpoint", type=Path, help="a gp2 checkpoint (save_model / converted)")
    source.add_argument("--model", help="a registered model name (with --weights)")
    parser.add_argument("--weights", type=Path, help="weights for --model")
    parser.add_argument("--input", required=True, help="an image, a folder (recursive) or a glob")
    parser.add_argument("--out", type=Path, required=True)
    spaces = [s.value for s in PredictionSpace]
    parser.add_argument("--space", choices=spaces, default=PredictionSpace.DEPTH.value)
    camera = parser.add_mutually_exclusive_group()
    camera.add_argument("--fov", type=float, help="horizontal field of view (degrees): PLY")
    camera.add_argument(
        "--focal", type=focal_argument, help="focal length (pixels), or auto (needs a PCM): PLY"
    )
    parser.add_argument("--pcm-checkpoint", type=Path, help="trained PCM for --focal auto")
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--short-side", type=int, default=384, help="network input shorter side")
    parser.add_argument(
        "--max-pixels",
        type=int,
        default=DEFAULT_MAX_PIXELS,
        help="largest network input (pixels); larger images are refused",
    )
    parser.add_argument(
        "--downscale",
        action="store_true",
        help="run images above --max-pixels at a smaller size instead",
    )
    parser.add_argument(
        "--fast", action="store_true", help="the library's inference fast path (prints its cost)"
    )
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    if args.model is not None and args.weights is None:
        parser.error("--model needs --weights")
    if args.batch_size < 1:
        parser.error("--batch-size must be at least 1")
    if args.focal == AUTO and args.pcm_checkpoint is None:
        parser.error(
            "--focal auto needs --pcm-checkpoint PATH (a PCM trained with "
            "`python scripts/train.py --config pcm_synthetic`: runs/pcm_synthetic/last.pt)"
        )
    if args.pcm_checkpoint is not None and args.focal != AUTO:
        parser.error("--pcm-checkpoint is used by --focal auto only")
    return args


AUTO = "auto"


def focal_argument(value: str) -> float | str:
    """``--focal``: pixels (> 0), or ``auto``."""
    if value == AUTO:
        return AUTO
    try:
        focal = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is neither pixels nor 'auto'") from None
    if not focal > 0:
        raise argparse.ArgumentTypeError(f"a focal length must be > 0 pixels, got {value}")
    return focal


def find_images(spec: str) -> tuple[list[Path], Path]:
    """The images ``spec`` names (sorted) and the folder their output paths are relative to."""
    path = Path(spec)
    if path.is_file():
        return [path], path.parent
    if path.is_dir():
        found = [p for p in path.rglob("*") if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES]
        return sorted(found), path
    matches = [Path(p) for p in glob.glob(spec, recursive=True)]
    found = sorted(p for p in matches if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    # Outputs keep the path below the pattern's fixed folder (before its first wildcard).
    fixed = re.split(r"[*?\[]", spec, maxsplit=1)[0]
    return found, Path(fixed) if fixed.endswith("/") else Path(fixed or ".").parent


def in_space(log_depth: np.ndarray, space: PredictionSpace) -> np.ndarray:
    """The prediction (log-depth, up to a shift) in ``space``."""
    values = {
        PredictionSpace.LOG_DEPTH: log_depth,
        PredictionSpace.DEPTH: np.exp(log_depth),
        PredictionSpace.DISPARITY: np.exp(-log_depth),
        PredictionSpace.LOG_DISPARITY: -log_depth,
    }[space]
    return values.astype(np.float32)


def camera_for(
    args: argparse.Namespace, height: int, width: int, focal_px: float | None = None
) -> np.ndarray | None:
    """K of an image from ``--fov``, ``--focal`` or the PCM's ``focal_px`` (centred principal
    point), else None."""
    if args.fov is not None:
        return intrinsics_from_fov(math.radians(args.fov), width, height)
    focal = focal_px if args.focal == AUTO else args.focal
    if focal is not None:
        return intrinsics_from_fov(2.0 * math.atan(width / (2.0 * focal)), width, height)
    return None


def recover_camera(pcm: PCM, log_depth: np.ndarray) -> dict[str, float | np.ndarray]:
    """The PCM chain on one prediction ``[H,W]``: ``depth`` (shift-corrected, up to scale),
    ``focal_px`` (pixels of this map) and ``shift``."""
    depth = torch.from_numpy(np.exp(log_depth.astype(np.float32)))[None, None]
    with torch.no_grad():
        out = pcm.recover(depth)
    return {
        "depth": out["depth"][0, 0].numpy(),
        "focal_px": float(out["focal_px"][0]),
        "shift": float(out["shift"][0]),
    }


def batches(images: list[Path], size: int) -> list[list[tuple[Path, np.ndarray]]]:
    """Consecutive images of one resolution, up to ``size`` per batch (one forward each)."""
    groups: list[list[tuple[Path, np.ndarray]]] = []
    for path in images:
        image = read_image_rgb(path)
        last = groups[-1] if groups else None
        if last and len(last) < size and last[0][1].shape == image.shape:
            last.append((path, image))
        else:
            groups.append([(path, image)])
    return groups


def write_outputs(
    stem: Path,
    image: np.ndarray,
    log_depth: np.ndarray,
    args: argparse.Namespace,
    pcm: PCM | None = None,
) -> dict[str, float | str]:
    """Every file of one image; returns its ``index.json`` entry (the 16-bit PNG's value range
    and, with a point cloud, its focal)."""
    stem.parent.mkdir(parents=True, exist_ok=True)
    values = in_space(log_depth, PredictionSpace(args.space))
    np.save(stem.with_suffix(".npy"), values)
    low, high = float(values.min()), float(values.max())
    scaled = (values - low) / max(high - low, 1e-12)
    write_png_uint16(stem.with_suffix(".png"), np.round(scaled * 65535).astype(np.uint16))
    depth = np.exp(log_depth)
    vmin, vmax = (float(np.percentile(depth, q)) for q in VIS_QUANTILES)
    vis = colorize_depth(depth, vmin=vmin, vmax=vmax)
    cv2.imwrite(str(stem.with_name(stem.name + "_vis.png")), vis)
    entry: dict[str, float | str] = {"min": low, "max": high}
    focal_px = None
    if pcm is not None:
        recovered = recover_camera(pcm, log_depth)
        depth, focal_px = recovered["depth"], recovered["focal_px"]
        entry.update(focal_source="pcm", shift=recovered["shift"])
    intrinsics = camera_for(args, *depth.shape, focal_px)
    if intrinsics is not None:
        points, colors = depth_to_points(depth, intrinsics, depth > 0, image)
        write_ply(stem.with_suffix(".ply"), points, colors)
        entry.setdefault("focal_source", "fov" if args.fov is not None else "focal")
        entry["focal_px"] = float(intrinsics[0, 0])
    return entry


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    images, base = find_images(args.input)
    if not images:
        raise SystemExit(f"no images found at {args.input!r} (suffixes {sorted(IMAGE_SUFFIXES)})")
    model = load_eval_model(args.checkpoint, args.model, args.weights, args.device)
    if args.fast:
        start = time.perf_counter()
        model = optimize_for_inference(model)
        print(f"fast path: prepared in {time.perf_counter() - start:.1f} s")
    pcm = load_pcm(args.pcm_checkpoint) if args.focal == AUTO else None
    index: dict[str, dict] = {}
    with tqdm(total=len(images), unit="img", disable=args.no_progress) as bar:
        for group in batches(images, args.batch_size):
            stacked = torch.from_numpy(np.stack([image for _, image in group])).permute(0, 3, 1, 2)
            log_depth = predict(
                model,
                stacked,
                short_side=args.short_side,
                max_pixels=args.max_pixels,
                too_large="downscale" if args.downscale else "refuse",
            )["log_depth"]
            for (path, image), prediction in zip(group, log_depth[:, 0].numpy()):
                relative = path.relative_to(base).with_suffix("")
                entry = write_outputs(args.out / relative, image, prediction, args, pcm)
                index[relative.as_posix()] = {"source": str(path), **entry}
            bar.update(len(group))
    write_json(args.out / "index.json", {"space": args.space, "png_range": index})
    builds = frozen_build_seconds(model)
    if builds:
        cells = ", ".join(f"{shape} {seconds:.1f} s" for shape, seconds in builds.items())
        print(f"fast path: frozen graphs built per network input: {cells}")
    print(f"wrote {len(images)} predictions ({args.space}) under {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run(main))
