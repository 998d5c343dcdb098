"""Score trained PCMs on held-out synthetic scenes; write ``docs/results/pcm.json``.

    python scripts/eval_pcm.py --run pixels=runs/pcm_synthetic/last.pt \\
        [--run voxels=runs/pcm_voxels/last.pt ...] [--compare pixels voxels ...] [--num 200]
        [--size 64 64] [--out FILE]

Every ``--run`` (a label and a ``task.name=pcm`` checkpoint) is scored on the same ``--num``
scenes of the synthetic test split (``--split val``: the validation scenes, on which designs are
chosen before the test split scores them), each perturbed from its own seed
(``gp2.evaluation.pcm_eval``). The headline is ``--headline`` (default: the first ``--run``),
named before scoring, so that it is never picked by its test score; each
``--compare A B`` adds the paired comparison of two runs' focal errors over the same scenes (the
sampling ablation of docs/results.md).
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

from gp2.cli import run
from gp2.data import build_dataset
from gp2.evaluation.pcm_eval import PCM_EVAL_SEED, evaluate_pcm_on_dataset
from gp2.experiments.pcm_report import pcm_report, run_record
from gp2.fileio import write_json
from gp2.models.pcm import load_pcm

REPO = Path(__file__).resolve().parents[1]


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--run", action="append", required=True, metavar="LABEL=CKPT")
    parser.add_argument("--num", type=int, default=200, help="held-out scenes")
    parser.add_argument(
        "--size", type=int, nargs=2, default=(64, 64), metavar=("H", "W"), help="scene size"
    )
    parser.add_argument("--seed", type=int, default=0, help="scene seed of the split")
    parser.add_argument(
        "--split", choices=("test", "val"), default="test",
        help="held-out scenes: test (the reported figures) or val (to choose between designs)",
    )  # fmt: skip
    parser.add_argument("--batch-size", type=int, default=16, help="scenes per batch")
    parser.add_argument(
        "--compare",
        nargs=2,
        action="append",
        default=[],
        metavar=("A", "B"),
        help="paired comparison of two runs",
    )
    parser.add_argument("--headline", help="the run the table reports (default: the first --run)")
    parser.add_argument(
        "--out", type=Path, default=REPO / "docs" / "results" / "pcm.json", help="results file"
    )
    args = parser.parse_args(argv)
    runs = {}
    for item in args.run:
        label, sep, path = item.partition("=")
        if not sep or not label:
            parser.error(f"--run {item!r} must be LABEL=CHECKPOINT")
        runs[label] = Path(path)
    args.runs = runs
    args.headline = args.headline or next(iter(runs))
    if args.headline not in runs:
        parser.error(f"--headline {args.headline!r}: not among the --run labels {sorted(runs)}")
    for pair in args.compare:
        if not set(pair) <= set(runs):
            parser.error(f"--compare {' '.join(pair)}: not among the --run labels {sorted(runs)}")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    dataset = build_dataset(
        "synthetic", None, args.split, num=args.num, size=tuple(args.size), seed=args.seed,
        geometry=False,
    )  # fmt: skip
    scored, records = {}, {}
    for label, path in args.runs.items():
        start = time.perf_counter()
        pcm = load_pcm(path)
        scored[label] = evaluate_pcm_on_dataset(
            pcm, dataset, seed=PCM_EVAL_SEED, batch_size=args.batch_size, progress=True
        )
        records[label] = {**run_record(path), "eval_s": round(time.perf_counter() - start, 1)}
        mean = scored[label]["mean"]["pcm"]
        print(
            f"{label}: focal rel err {mean['focal_rel_err']:.4f}, shift err {mean['shift_err']:.4f}"
        )
    best = args.headline
    scenes = {"dataset": "synthetic", "split": args.split, "size": list(args.size),
              "scene_seed": args.seed, "batch_size": args.batch_size}  # fmt: skip
    command = "python scripts/eval_pcm.py " + shlex.join(argv or sys.argv[1:])
    out = pcm_report(scored, records, best, scenes, args.compare, command)
    write_json(args.out, out)
    print(f"wrote {args.out} (headline: {best})")
    return 0


if __name__ == "__main__":
    raise SystemExit(run(main))
