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

import torch

from gp2.cli import run
from gp2.evaluation import ALIGNMENTS, PREDICTION_SPACES, get_protocol, open_eval_dataset
from gp2.evaluation.evaluator import evaluate_predictions
from gp2.evaluation.predictions import file_predictor, model_predictor
from gp2.evaluation.visualize import draw_pcm_scenes, drawing_hook
from gp2.models.io import choose_short_side, load_eval_model
from gp2.models.pcm import load_pcm
from gp2.structures import Alignment


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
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
    parser.add_argument("--split", help="split (default: the protocol's; PCM scenes: test)")
    parser.add_argument("--num", type=int, default=4, help="samples to draw (the first N)")
    parser.add_argument(
        "--alignment", choices=[a.value for a in ALIGNMENTS], default=Alignment.SCALE.value,
        help="how the prediction is aligned to the GT",
    )  # fmt: skip
    parser.add_argument("--ascii", action="store_true", help="ASCII PLY (default: binary)")
    parser.add_argument(
        "--short-side", type=int, help="network shorter side (px); None: the trained one, else 384"
    )
    parser.add_argument(
        "--device", default="cuda" if torch.cuda.is_available() else "cpu", help="torch device"
    )
    args = parser.parse_args(argv)
    if args.predictions is not None and args.space is None:
        parser.error("--predictions needs --space")
    if args.model is not None and args.weights is None:
        parser.error("--model needs --weights")
    if args.pcm_checkpoint is not None and args.dataset != "synthetic":
        parser.error("--pcm-checkpoint draws synthetic scenes (their focal is known)")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.pcm_checkpoint is not None:
        pcm = load_pcm(args.pcm_checkpoint)
        split = args.split or "test"
        for path in draw_pcm_scenes(pcm, args.out, args.num, args.size, split, args.root):
            print(f"wrote {path}")
        return 0
    protocol = get_protocol(args.dataset)
    dataset = open_eval_dataset(
        protocol, args.root, args.split, allow_partial=True, manifest_dir=args.out / "manifests"
    ).dataset
    if args.predictions is not None:
        predictor, space = file_predictor(args.predictions, args.dataset), args.space
    else:
        model = load_eval_model(args.checkpoint, args.model, args.weights, args.device)
        short_side, why = choose_short_side(model, args.short_side)
        print(f"network short side {short_side} px ({why})")
        predictor = model_predictor(model, args.device, short_side)
        space = getattr(model, "output_space", "log_depth")
    hook = drawing_hook(args.out / args.dataset, Alignment(args.alignment), not args.ascii)
    evaluate_predictions(
        dataset, predictor, space, protocol, device=args.device, progress=False,
        max_samples=args.num, row_hooks=[hook],
    )  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(run(main))
