"""Score trained PCMs on held-out synthetic scenes; write ``docs/results/pcm.json``.

    python scripts/eval_pcm.py --run final=runs/pcm_synthetic/last.pt \\
        [--run other=runs/pcm_other/last.pt ...] [--compare final other ...] [--split val]

Every ``--run`` (a label and a ``task.name=pcm`` checkpoint) is scored on the same scenes: by
default the sealed test split ``pcm_scenes`` of docs/results/sealed_splits.json (the reported
figures: 200 scenes at 64x64, scored whole), or ``--split val`` (``--num`` scenes from
``--seed``: the validation scenes designs are chosen on), each perturbed from its own seed. The
primary baseline is the constant focal (and shift) fitted on the headline run's training
scenes; the 60° start is the second. The headline is ``--headline`` (default: the first
``--run``), named before scoring; each ``--compare A B`` adds the paired comparison of two
runs' focal errors over the same scenes (paired t, df, p). Logic: gp2/experiments/pcm_report.py.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import torch

from gp2.cli import run
from gp2.experiments.pcm_report import held_out_scenes, pcm_report, report_lines
from gp2.experiments.sealed import DEVELOPMENT_SPLIT, SEALED_SPLIT, scored_before
from gp2.fileio import write_json

REPO = Path(__file__).resolve().parents[1]


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--run", action="append", required=True, metavar="LABEL=CKPT",
                        help="a trained PCM checkpoint and its row label (repeatable)")  # fmt: skip
    parser.add_argument("--split", choices=(SEALED_SPLIT, DEVELOPMENT_SPLIT), default="test",
                        help="test: the sealed split; val: development scenes")  # fmt: skip
    parser.add_argument("--num", type=int, default=200, help="held-out scenes")
    parser.add_argument("--size", type=int, nargs=2, default=(64, 64), metavar=("H", "W"),
                        help="scene size")  # fmt: skip
    parser.add_argument("--seed", type=int, default=0, help="scene seed of --split val")
    parser.add_argument("--batch-size", type=int, default=16, help="scenes per batch")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads (small clouds: more threads only contend)")  # fmt: skip
    parser.add_argument("--fit-scenes", type=int, help="training scenes the constant is fit on "
                        "(default: all of the headline run's)")  # fmt: skip
    parser.add_argument("--compare", nargs=2, action="append", default=[], metavar=("A", "B"),
                        help="paired comparison of two runs")  # fmt: skip
    parser.add_argument("--headline", help="the run the table reports (default: the first --run)")
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "results" / "pcm.json",
                        help="results file")  # fmt: skip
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
    torch.set_num_threads(args.threads)
    scenes = held_out_scenes(args.split, args.num, tuple(args.size), args.seed)
    out = pcm_report(
        args.runs, args.headline, args.split, scenes, [tuple(p) for p in args.compare],
        batch_size=args.batch_size, fit_samples=args.fit_scenes,
        scored_before=scored_before(args.out),
    )  # fmt: skip
    out = {"command": shlex.join(["python", "scripts/eval_pcm.py", *(argv or sys.argv[1:])]),
           **out}  # fmt: skip
    print("\n".join(report_lines(out)))
    write_json(args.out, out)
    print(f"wrote {args.out} (headline: {args.headline})")
    return 0


if __name__ == "__main__":
    raise SystemExit(run(main))
