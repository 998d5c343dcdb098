"""Score a gp2 model, or saved predictions of any method, under the official GP² protocol.

    python scripts/eval.py --datasets tum nyu sintel diw eth3d ibims1 --root nyu=DIR ...
        (--checkpoint CKPT | --model NAME --weights W | --predictions DIR --space SPACE)
        --out OUT [--split test] [--max-samples N] [--allow-partial] [--skip-bad] [--debug]

Writes ``OUT/summary.json`` (``{dataset: {"scale": {...}, "scale_shift": {...}, "extra": {...},
"num_samples": n}}``),
``OUT/<dataset>.csv`` (one row per sample) and ``OUT/table.md`` (the paper's Table 1 layout).
Predictions are read from ``DIR/<dataset>/<id>.{npy,pfm,png}`` at any resolution; ``<id>`` is
the sample's ``id``. ``synthetic`` needs no root: it renders its procedural test split.
The whole split is read before an unreadable sample stops the run, so one error names every bad
file; ``--skip-bad`` scores the rest and lists them in ``summary.json`` (``bad_samples``).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

import torch

from gp2.cli import run
from gp2.data.evalsets import open_eval_dataset
from gp2.evaluation import ALIGNMENTS, PREDICTION_SPACES, PROTOCOLS, get_protocol
from gp2.evaluation.evaluator import evaluate_predictions, run_on_dataset
from gp2.evaluation.predictions import PredictionWriter, file_predictor, model_predictor
from gp2.evaluation.protocols import GroundTruth
from gp2.evaluation.reference import REFERENCES, compare_lines, reference_row
from gp2.evaluation.report import markdown_table, write_rows_csv, write_text
from gp2.evaluation.scoring import OrdinalEvaluator
from gp2.fileio import write_json
from gp2.models.inference import DEFAULT_MAX_PIXELS
from gp2.models.io import load_eval_model

ALIGNMENT_CHOICES = ("default", *(a.value for a in ALIGNMENTS))


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", nargs="+", required=True, help=f"of: {', '.join(PROTOCOLS)}")
    parser.add_argument("--root", action="append", default=[], metavar="NAME=DIR")
    parser.add_argument("--config", help="take roots from this config's data.roots (flags win)")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--checkpoint", type=Path, help="a gp2 checkpoint (save_model / last.pt)")
    source.add_argument("--model", help="a registered model name (with --weights)")
    source.add_argument("--predictions", type=Path, help="DIR/<dataset>/<id>.npz|.npy|.pfm|.png")
    parser.add_argument("--weights", type=Path, help="weights for --model (checkpoint or state)")
    parser.add_argument("--space", choices=PREDICTION_SPACES, help="space of --predictions")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--split", default=None, help="default: each protocol's split (test)")
    parser.add_argument("--max-samples", type=int, default=None, help="score the first N only")
    parser.add_argument("--allow-partial", action="store_true", help="score an incomplete split")
    parser.add_argument(
        "--skip-bad", action="store_true",
        help="score the readable samples, list the others in summary.json (default: refuse)",
    )  # fmt: skip
    parser.add_argument(
        "--max-pixels", type=int, default=DEFAULT_MAX_PIXELS,
        help="refuse a sample whose network input has more pixels",
    )  # fmt: skip
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--batch-size", type=int, default=1)
    parser.add_argument("--short-side", type=int, default=384, help="network input shorter side")
    parser.add_argument("--save-predictions", type=Path, help="also save DIR/<dataset>/<id>.npz")
    parser.add_argument("--name", default=None, help="row name in table.md (default: the source)")
    parser.add_argument(
        "--alignment", choices=ALIGNMENT_CHOICES, default="default",
        help="alignment of table.md (default: picked by the output space; both are in the JSON)",
    )  # fmt: skip
    parser.add_argument("--synthetic-num", type=int, default=None, help="synthetic test images")
    parser.add_argument("--synthetic-size", default=None, metavar="HxW", help="e.g. 240x320")
    parser.add_argument(
        "--reference", choices=sorted(REFERENCES),
        help="print the published row of the model (--checkpoint's preset, --model, or --name) "
        "beside gp2's numbers, with the difference",
    )  # fmt: skip
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    if args.predictions is not None and args.space is None:
        parser.error("--predictions needs --space (one of " + ", ".join(PREDICTION_SPACES) + ")")
    if args.model is not None and args.weights is None:
        parser.error("--model needs --weights")
    for item in args.root:
        if "=" not in item:
            parser.error(f"--root takes NAME=DIR, got {item!r}")
    return args


def dataset_roots(args: argparse.Namespace) -> dict[str, str | None]:
    """Roots by dataset: ``--root`` flags, then ``--config``'s ``data.roots``, then
    ``$GP2_DATA_ROOT/<dataset>`` when that folder exists."""
    from gp2.config import DATA_ROOT_ENV, load_config

    roots: dict[str, str | None] = {}
    if args.config:
        roots.update(load_config(args.config).data.roots)
    roots.update(item.split("=", 1) for item in args.root)
    base = os.environ.get(DATA_ROOT_ENV)
    for name in args.datasets:
        if name not in roots and base and (Path(base) / name).is_dir():
            roots[name] = str(Path(base) / name)
    return roots


def synthetic_options(args: argparse.Namespace) -> dict[str, Any]:
    """``num``/``size`` of the procedural synthetic test split, when given."""
    options: dict[str, Any] = {}
    if args.synthetic_num is not None:
        options["num"] = args.synthetic_num
    if args.synthetic_size is not None:
        options["size"] = tuple(int(v) for v in args.synthetic_size.lower().split("x"))
    return options


def evaluate_dataset(name: str, root: str | None, model, args) -> tuple[dict, list[dict]]:
    """Summary and per-sample rows of one dataset."""
    protocol = get_protocol(name)
    options = synthetic_options(args) if name == "synthetic" else {}
    dataset, note = open_eval_dataset(
        name, root, args.split, allow_partial=args.allow_partial,
        manifest_dir=args.out / "manifests", **options,
    )  # fmt: skip
    if note:
        print(f"warning: scoring a partial split: {note}", file=sys.stderr)
    if args.predictions is not None:
        predictor, space = file_predictor(args.predictions, name), args.space
    else:
        predictor = model_predictor(model, args.device, args.short_side, args.max_pixels)
        space = getattr(model, "output_space", "log_depth")
    writers = []
    if args.save_predictions is not None:
        writers.append(PredictionWriter(args.save_predictions, name))
    on_bad = "skip" if args.skip_bad else "raise"
    loop = {"device": args.device, "batch_size": args.batch_size, "progress": not args.no_progress,
            "max_samples": args.max_samples, "on_bad": on_bad}  # fmt: skip
    if protocol.ground_truth is GroundTruth.ORDINAL:  # DIW: WHDR of ordinal pairs
        ordinal = OrdinalEvaluator(protocol, space)
        bad = run_on_dataset(dataset, predictor, space, protocol, [ordinal, *writers], **loop)
        summary = {**ordinal.evaluate(), "rows": ordinal.rows}
        if bad:
            summary["bad_samples"] = bad
    else:
        summary = evaluate_predictions(
            dataset, predictor, space, protocol, return_rows=True, consumers=writers, **loop
        )
    for line in summary.get("bad_samples", []):
        print(f"warning: skipped {name} {line}", file=sys.stderr)
    rows = summary.pop("rows")
    if args.max_samples is not None and args.max_samples < len(dataset):
        note = (note + "; " if note else "") + f"first {args.max_samples} of {len(dataset)} samples"
    if note:
        summary["partial"] = note
    return summary, rows


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    roots = dataset_roots(args)
    unknown = [d for d in args.datasets if d not in PROTOCOLS]
    if unknown:
        get_protocol(unknown[0])  # raises, listing the known protocols
    model = None
    if args.predictions is None:
        model = load_eval_model(args.checkpoint, args.model, args.weights, args.device)
    args.out.mkdir(parents=True, exist_ok=True)
    results: dict[str, Any] = {}
    for name in args.datasets:
        summary, rows = evaluate_dataset(name, roots.get(name), model, args)
        results[name] = summary
        write_rows_csv(args.out / f"{name}.csv", rows)
        write_json(args.out / "summary.json", results)  # after each dataset: partial progress
        print(f"{name}: {_headline_line(summary)}")
    row_name = args.name or str(args.checkpoint or args.model or args.predictions)
    table = markdown_table({row_name: results}, alignment=args.alignment)
    write_text(args.out / "table.md", table)
    print(table)
    if args.reference is not None:
        preset = args.model or getattr(model, "config", {}).get("name") or args.name
        reference = reference_row(args.reference, preset or "")
        lines = compare_lines(reference, results) if reference else []
        print("\n".join(lines) or f"{args.reference} publishes no row for {preset!r}")
    return 0


def _headline_line(summary: dict[str, Any]) -> str:
    headline = summary["headline"]
    values = {a.value: summary[a.value].get(headline) for a in ALIGNMENTS}
    shown = ", ".join(f"{a} {headline} {v:.4f}" for a, v in values.items() if v is not None)
    line = f"{shown} over {summary['num_scored']} of {summary['num_samples']} samples"
    too_few = summary["num_samples"] - summary["num_scored"]
    if too_few:
        line += f" ({too_few} with too few valid pixels)"
    if summary.get("bad_samples"):
        line += f"; {len(summary['bad_samples'])} unreadable samples skipped"
    return line


if __name__ == "__main__":
    raise SystemExit(run(main))
