"""Predict depth for images with any gp2 checkpoint (trained here or converted from a release).

    python scripts/predict.py --checkpoint CKPT --input IMAGE|DIR|"GLOB" --out OUT
        [--space depth|log_depth|disparity|log_disparity] [--short-side S]
        [--fov DEG | --focal PX | --focal auto --pcm-checkpoint PCM] [--batch-size N] [--fast]

Per input ``IN/a/x.jpg`` (``DIR`` is searched recursively), under ``OUT``: ``a/x.jpg.npy`` (float32
``[H,W]`` in ``--space``, at the image's resolution), ``a/x.jpg.png`` (the same map as a 16-bit
PNG), ``a/x.jpg_vis.png`` (image | depth | colour bar) and, with ``--fov`` (horizontal, degrees)
or ``--focal`` (pixels; ``auto``: the trained point-cloud module's, docs/design.md §5), the point
cloud ``a/x.jpg.ply``. ``OUT/index.json`` (merged across runs) says per input what its maps
hold, the 16-bit PNG's ``png_min``/``png_max``, the focal and the run (code, checkpoint sha256).
The network's shorter side is the checkpoint's training one (``--short-side`` overrides; 384 when
it does not say). Refused before anything is written: an
``OUT`` in an input folder, an output outside ``OUT`` or over a file ``index.json`` does not list
as this image's. An unreadable image is named and skipped; the others are written, and the exit
code is then 6. ``--fast`` runs the library's inference fast path and prints what it cost.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import torch

from gp2 import predict as files
from gp2.cli import run
from gp2.models.inference import DEFAULT_MAX_PIXELS, frozen_build_seconds, optimize_for_inference
from gp2.models.io import choose_short_side, load_eval_model
from gp2.models.pcm import load_pcm
from gp2.structures import PredictionSpace


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--checkpoint", type=Path, help="a gp2 checkpoint (save_model / converted)")
    source.add_argument("--model", help="a registered model name (with --weights)")
    parser.add_argument("--weights", type=Path, help="weights for --model")
    parser.add_argument("--input", required=True, help="an image, a folder (recursive) or a glob")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    spaces = [s.value for s in PredictionSpace]
    parser.add_argument(
        "--space", choices=spaces, default=PredictionSpace.DEPTH.value, help="space of the maps"
    )
    camera = parser.add_mutually_exclusive_group()
    camera.add_argument(
        "--fov", type=files.fov_degrees, help="horizontal FoV, (0, 180) degrees: PLY"
    )
    camera.add_argument("--focal", type=files.focal_pixels, help="focal (pixels > 0) or auto: PLY")
    parser.add_argument("--pcm-checkpoint", type=Path, help="trained PCM for --focal auto")
    parser.add_argument("--batch-size", type=int, default=4, help="images per forward pass")
    parser.add_argument(
        "--device", default="cuda" if torch.cuda.is_available() else "cpu", help="torch device"
    )
    parser.add_argument(
        "--short-side", type=int, help="network shorter side (px); None: the trained one, else 384"
    )
    parser.add_argument("--max-pixels", type=int, default=DEFAULT_MAX_PIXELS,
                        help="largest network input (px); larger images are skipped")  # fmt: skip
    parser.add_argument("--downscale", action="store_true",
                        help="run images above --max-pixels at a smaller size")  # fmt: skip
    parser.add_argument("--fast", action="store_true", help="the inference fast path")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    if args.model is not None and args.weights is None:
        parser.error("--model needs --weights")
    for flag in ("batch_size", "short_side", "max_pixels"):
        if getattr(args, flag) is not None and getattr(args, flag) < 1:
            parser.error(f"--{flag.replace('_', '-')} must be at least 1")
    if args.focal == files.AUTO and args.pcm_checkpoint is None:
        parser.error(
            "--focal auto needs --pcm-checkpoint PATH (a PCM trained with "
            "`python scripts/train.py --config pcm_synthetic`: runs/pcm_synthetic/last.pt)"
        )
    if args.pcm_checkpoint is not None and args.focal != files.AUTO:
        parser.error("--pcm-checkpoint is used by --focal auto only")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    settings = files.PredictSettings(
        space=PredictionSpace(args.space), batch_size=args.batch_size, fov_deg=args.fov,
        focal_px=args.focal, max_pixels=args.max_pixels,
        too_large="downscale" if args.downscale else "refuse",
    )  # fmt: skip
    planned = files.plan_outputs(files.find_inputs(args.input), args.out, settings.kinds)
    index = files.PredictionIndex(args.out)
    index.check_free(planned, settings.kinds)
    model = load_eval_model(args.checkpoint, args.model, args.weights, args.device)
    pcm = load_pcm(args.pcm_checkpoint) if args.focal == files.AUTO else None
    short_side, why = choose_short_side(model, args.short_side)
    settings = dataclasses.replace(settings, short_side=short_side)
    print(f"network short side {short_side} px ({why})")
    if args.fast:
        start = time.perf_counter()
        model = optimize_for_inference(model)
        print(f"fast path: prepared in {time.perf_counter() - start:.1f} s")
    index.start_run(files.run_record(model, args.checkpoint or args.weights, settings, why))
    progress = not args.no_progress
    report = files.predict_files(model, planned, index, settings, pcm, progress=progress)
    builds = frozen_build_seconds(model)
    if builds:
        cells = ", ".join(f"{shape} {seconds:.1f} s" for shape, seconds in builds.items())
        print(f"fast path: frozen graphs built per network input: {cells}")
    print(f"wrote {len(report.written)} of {len(planned)} predictions ({args.space}) under "
          f"{args.out}; index {index.path}")  # fmt: skip
    report.raise_if_skipped()
    return 0


if __name__ == "__main__":
    raise SystemExit(run(main))
