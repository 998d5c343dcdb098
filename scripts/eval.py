"""Score a gp2 model, or saved predictions of any method, under the official GP² protocol.

    python scripts/eval.py --datasets tum nyu sintel eth3d ibims1 --root nyu=DIR --root tum=DIR ...
        (--checkpoint CKPT | --model NAME --weights W | --predictions DIR --space SPACE)
        --out OUT [--split test] [--max-samples N] [--allow-partial]

Writes ``OUT/summary.json`` (``{dataset: {"uts": {...}, "utss": {...}, "num_samples": n}}``),
``OUT/<dataset>.csv`` (one row per sample) and ``OUT/table.md`` (the paper's Table 1 layout).
Predictions are read from ``DIR/<dataset>/<id>.{npy,pfm,png}`` at any resolution; ``<id>`` is
the sample's ``id``. ``synthetic`` needs no root: it renders its procedural test split.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import torch

from gp2.data import build_dataset
from gp2.data.manifest import resolve_manifest, write_manifest
from gp2.evaluation import PREDICTION_SPACES, PROTOCOLS, get_protocol
from gp2.evaluation.evaluator import (
    evaluate_predictions,
    file_predictor,
    model_predictor,
    saving_predictor,
)
from gp2.evaluation.report import markdown_table, write_json, write_rows_csv, write_text
from gp2.registry import DATASETS


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", nargs="+", required=True, help=f"of: {', '.join(PROTOCOLS)}")
    parser.add_argument("--root", action="append", default=[], metavar="NAME=DIR")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--checkpoint", type=Path, help="a gp2 checkpoint (save_model / last.pt)")
    source.add_argument("--model", help="a registered model name (with --weights)")
    source.add_argument("--predictions", type=Path, help="DIR/<dataset>/<id>.npy|.pfm|.png")
    parser.add_argument("--weights", type=Path, help="weights for --model (checkpoint or state)")
    parser.add_argument("--space", choices=PREDICTION_SPACES, help="space of --predictions")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--split", default=None, help="default: each protocol's split (test)")
    parser.add_argument("--max-samples", type=int, default=None, help="score the first N only")
    parser.add_argument("--allow-partial", action="store_true", help="score an incomplete split")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--batch-size", type=int, default=1)
    parser.add_argument("--short-side", type=int, default=384, help="network input shorter side")
    parser.add_argument("--save-predictions", type=Path, help="also save DIR/<dataset>/<id>.npy")
    parser.add_argument("--name", default=None, help="row name in table.md (default: the source)")
    parser.add_argument("--synthetic-num", type=int, default=None, help="synthetic test images")
    parser.add_argument("--synthetic-size", default=None, metavar="HxW", help="e.g. 240x320")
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


def load_model(args: argparse.Namespace) -> torch.nn.Module:
    """The model named by ``--checkpoint`` or ``--model/--weights``, on ``--device``."""
    from gp2.models import build_model, describe_mismatch
    from gp2.models import load_model as load_checkpoint

    if args.checkpoint is not None:
        return load_checkpoint(args.checkpoint).to(args.device).eval()
    model = build_model(args.model)
    if not args.weights.is_file():
        raise FileNotFoundError(f"--weights {args.weights} does not exist")
    loaded = torch.load(args.weights, map_location="cpu", weights_only=True)
    state = loaded["model"] if isinstance(loaded, dict) and "model" in loaded else loaded
    problems = describe_mismatch(model.state_dict(), state)
    if problems:
        raise ValueError(f"--weights {args.weights} do not fit model {args.model!r}: {problems}")
    model.load_state_dict(state)
    return model.to(args.device).eval()


def build_eval_dataset(name: str, root: str | None, split: str, args: argparse.Namespace):
    """The dataset ``name``: completeness checked, manifest made from a scan if there is none.

    Returns ``(dataset, note)``; ``note`` describes an incomplete split scored with
    ``--allow-partial`` (None for a complete one).
    """
    if name == "synthetic" and root is None:
        options: dict[str, Any] = {}
        if args.synthetic_num is not None:
            options["num"] = args.synthetic_num
        if args.synthetic_size is not None:
            options["size"] = tuple(int(v) for v in args.synthetic_size.lower().split("x"))
        return build_dataset("synthetic", root=None, split=split, **options), None
    if root is None:
        raise ValueError(f"dataset {name!r} needs its folder: pass --root {name}=DIR")
    adapter = DATASETS.get(name)
    note = None
    if hasattr(adapter, "missing_report"):
        report = adapter.missing_report(root, split)
        if not report.complete:
            if not args.allow_partial:
                raise FileNotFoundError(
                    f"incomplete download: {report}. Complete it, or pass --allow-partial to "
                    f"score only the samples found (the summary then records it)."
                )
            note = str(report)
            print(f"warning: scoring a partial split: {note}", file=sys.stderr)
    return build_dataset(
        name, root, split, manifest=_manifest(adapter, name, root, split, args)
    ), note


def _manifest(adapter, name: str, root: str, split: str, args: argparse.Namespace) -> Path:
    """The dataset's manifest, or one written under OUT/manifests from a scan of ``root``."""
    try:
        return resolve_manifest(name, split, root)
    except FileNotFoundError:
        rows = adapter.scan(Path(root), split)
        if not rows:
            raise FileNotFoundError(f"found no {name}/{split} samples under {root}") from None
        path = args.out / "manifests" / name / f"{split}.txt"
        return write_manifest(path, name, split, adapter.columns, rows, root=str(root))


def default_split(name: str, args: argparse.Namespace) -> str:
    return args.split or get_protocol(name).split


def evaluate_dataset(name: str, root: str | None, model, args) -> tuple[dict, list[dict]]:
    """Summary and per-sample rows of one dataset."""
    protocol = get_protocol(name)
    dataset, note = build_eval_dataset(name, root, default_split(name, args), args)
    if args.predictions is not None:
        predictor, space = file_predictor(args.predictions, name, args.space), args.space
    else:
        predictor = model_predictor(model, args.device, args.short_side)
        space = getattr(model, "output_space", "log_depth")
    if args.save_predictions is not None:
        predictor = saving_predictor(predictor, args.save_predictions, name)
    summary = evaluate_predictions(
        dataset, predictor, space, protocol, device=args.device, batch_size=args.batch_size,
        progress=not args.no_progress, max_samples=args.max_samples, return_rows=True,
    )  # fmt: skip
    rows = summary.pop("rows")
    if args.max_samples is not None and args.max_samples < len(dataset):
        note = (note + "; " if note else "") + f"first {args.max_samples} of {len(dataset)} samples"
    if note:
        summary["partial"] = note
    return summary, rows


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    roots = dict(item.split("=", 1) for item in args.root)
    unknown = [d for d in args.datasets if d not in PROTOCOLS]
    if unknown:
        get_protocol(unknown[0])  # raises, listing the known protocols
    model = None if args.predictions is not None else load_model(args)
    args.out.mkdir(parents=True, exist_ok=True)
    results: dict[str, Any] = {}
    for name in args.datasets:
        summary, rows = evaluate_dataset(name, roots.get(name), model, args)
        results[name] = summary
        write_rows_csv(args.out / f"{name}.csv", rows)
        write_json(args.out / "summary.json", results)  # after each dataset: partial progress
        print(f"{name}: {_headline_line(summary)}")
    row_name = args.name or str(args.checkpoint or args.model or args.predictions)
    table = markdown_table({row_name: results})
    write_text(args.out / "table.md", table)
    print(table)
    return 0


def _headline_line(summary: dict[str, Any]) -> str:
    headline = summary["headline"]
    values = {a: summary[a].get(headline) for a in ("uts", "utss")}
    shown = ", ".join(f"{a} {headline} {v:.4f}" for a, v in values.items() if v is not None)
    return f"{shown} over {summary['num_samples']} samples"


if __name__ == "__main__":
    raise SystemExit(main())
