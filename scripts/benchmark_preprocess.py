"""Frames/s of the stereo -> UTSS pass at 1 and 2 workers, at the datasets' real resolutions
(gp2.bench.preprocess): the pool's scaling against the machine's own ceiling, in one run.

    python scripts/benchmark_preprocess.py [--per-worker 6] [--rounds 4] [--kernel-calls 2]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from gp2.bench.preprocess import preprocess_report, verdict_lines
from gp2.bench.preprocess_runs import SHAPES
from gp2.cli import run
from gp2.fileio import write_json

OUT = Path(__file__).resolve().parents[1] / "docs" / "results" / "preprocess_scaling.json"


def main(argv: list[str]) -> int:
    formatter = argparse.ArgumentDefaultsHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=formatter)
    parser.add_argument("--per-worker", type=int, default=6, help="frames per worker per run")
    parser.add_argument("--rounds", type=int, default=4, help="1- and 2-worker runs, ABBA")
    calls = "calls of the matching kernel per process per round (the machine's ceiling)"
    parser.add_argument("--kernel-calls", type=int, default=2, help=calls)
    parser.add_argument("--shapes", nargs="+", default=list(SHAPES), choices=list(SHAPES))
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    report = preprocess_report(argv, args.per_worker, args.rounds, args.shapes, args.kernel_calls)
    write_json(args.out, report)
    print("\n".join(verdict_lines(report)))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run(main))
