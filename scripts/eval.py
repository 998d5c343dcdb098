"""Score a gp2 model, or saved predictions of any method, under the official GP² protocol.

    python scripts/eval.py --datasets tum nyu sintel diw eth3d ibims1 --root nyu=DIR ...
        (--checkpoint CKPT | --model NAME --weights W | --predictions DIR --space SPACE) --out OUT

Writes OUT/summary.json ({"datasets": {dataset: result}, "provenance": {...}}), OUT/<dataset>.csv
(one row per sample) and OUT/table.md (the paper's Table 1 layout): see gp2.evaluation.runner.
Roots: --root NAME=DIR, then --config's data.roots, then $GP2_DATA_ROOT/NAME.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from gp2.cli import run
from gp2.evaluation import ALIGNMENTS, PREDICTION_SPACES, PROTOCOLS
from gp2.evaluation.datasets import explicit_roots
from gp2.evaluation.predictions import PredictionSource
from gp2.evaluation.reference import REFERENCES
from gp2.evaluation.runner import EvalRun, eval_provenance, run_evaluation
from gp2.models.inference import DEFAULT_MAX_PIXELS
from gp2.models.io import load_eval_model


def positive(text: str) -> int:
    """argparse type: an integer >= 1."""
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return int(text)


def size(text: str) -> tuple[int, int]:
    """argparse type: ``HxW`` in pixels."""
    height, _, width = text.lower().partition("x")
    return positive(height), positive(width)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    formatter = argparse.ArgumentDefaultsHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=formatter)
    add = parser.add_argument
    add("--datasets", nargs="+", required=True, help=f"of: {', '.join(PROTOCOLS)}")
    add("--root", action="append", default=[], metavar="NAME=DIR", help="a dataset's folder")
    add("--config", help="take roots from this config's data.roots (--root wins)")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--checkpoint", type=Path, help="a gp2 checkpoint (save_model / last.pt)")
    source.add_argument("--model", help="a registered model name (with --weights)")
    source.add_argument("--predictions", type=Path, help="DIR/<dataset>/<id>.npz|.npy|.pfm|.png")
    add("--weights", type=Path, help="weights for --model (checkpoint or state dict)")
    add("--space", choices=PREDICTION_SPACES, help="space of --predictions")
    add("--out", type=Path, required=True, help="folder of the results")
    add("--overwrite", action="store_true", help="replace another evaluation's results in --out")
    add("--split", help="split to score (None: each protocol's, test)")
    add("--max-samples", type=positive, help="score the first N only (marked partial)")
    add("--allow-partial", action="store_true", help="score an incomplete split (marked partial)")
    add("--skip-bad", action="store_true", help="score the readable samples, list the others")
    add("--max-pixels", type=positive, default=DEFAULT_MAX_PIXELS,
        help="refuse a sample whose network input has more pixels")  # fmt: skip
    add("--device", default="cuda" if torch.cuda.is_available() else "cpu", help="torch device")
    add("--batch-size", type=positive, default=1, help="samples per forward")
    add("--short-side", type=positive, default=384, help="network input shorter side")
    add("--save-predictions", type=Path, help="also save DIR/<dataset>/<id>.npz")
    add("--name", help="row name in table.md (None: the source)")
    alignments = ("default", *(a.value for a in ALIGNMENTS))
    add("--alignment", choices=alignments, default="default", help="of table.md (by the space)")
    add("--synthetic-num", type=positive, help="synthetic test images")
    add("--synthetic-size", type=size, metavar="HxW", help="synthetic image size, e.g. 240x320")
    add("--reference", choices=sorted(REFERENCES),
        help="print and save the published row of the model (--checkpoint's preset, --model or "
        "--name) beside gp2's, with the difference")  # fmt: skip
    add("--allow-partial-reference", action="store_true",
        help="compare a partially scored split with the published row too")  # fmt: skip
    add("--no-progress", action="store_true", help="no progress bars")
    args = parser.parse_args(argv)
    if args.predictions is not None and args.space is None:
        parser.error("--predictions needs --space (one of " + ", ".join(PREDICTION_SPACES) + ")")
    if args.model is not None and args.weights is None:
        parser.error("--model needs --weights")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    model = None
    if args.predictions is None:
        model = load_eval_model(args.checkpoint, args.model, args.weights, args.device)
    source = PredictionSource(model, args.predictions, args.space, args.short_side, args.max_pixels)
    synthetic = {"num": args.synthetic_num, "size": args.synthetic_size}
    files = {"checkpoint": args.checkpoint, "model_name": args.model, "weights": args.weights}
    evaluation = EvalRun(
        datasets=tuple(args.datasets), out=args.out, roots=explicit_roots(args.root, args.config),
        split=args.split, allow_partial=args.allow_partial, max_samples=args.max_samples,
        on_bad="skip" if args.skip_bad else "raise", device=args.device,
        batch_size=args.batch_size, progress=not args.no_progress,
        dataset_options={"synthetic": {k: v for k, v in synthetic.items() if v is not None}},
        save_predictions=args.save_predictions,
        name=args.name or str(args.checkpoint or args.model or args.predictions),
        alignment=args.alignment, reference=args.reference,
        reference_model=args.model or getattr(model, "config", {}).get("name") or args.name,
        allow_partial_reference=args.allow_partial_reference, overwrite=args.overwrite,
        provenance=eval_provenance(source, **files),
    )  # fmt: skip
    run_evaluation(evaluation, source)
    return 0


if __name__ == "__main__":
    raise SystemExit(run(main))
