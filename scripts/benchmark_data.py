"""Training-data throughput per dataset shape (gp2.bench.loader): real adapters, real train
transform, 384² crops, in-process and with 2 workers, in one run.

    python scripts/benchmark_data.py --shape all --out docs/results/loader.json
    python scripts/benchmark_data.py --shape vga megadepth [--workers 0 2] [--batches 20]

The shapes and their files: gp2/bench/loader_files.py; what is timed: gp2/bench/loader.py.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from gp2.bench.loader import loader_report
from gp2.bench.loader_files import SHAPES
from gp2.cli import run
from gp2.fileio import write_json


def main(argv: list[str]) -> int:
    formatter = argparse.ArgumentDefaultsHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=formatter)
    parser.add_argument("--shape", nargs="+", default=["vga"], choices=[*SHAPES, "all"])
    parser.add_argument("--workers", type=int, nargs="+", default=[0, 2])
    parser.add_argument("--batches", type=int, default=20, help="timed batches per setting")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--images", type=int, default=16, help="distinct input files per shape")
    parser.add_argument("--out", type=Path, help="write the figures as JSON here")
    args = parser.parse_args(argv)
    shapes = list(SHAPES) if "all" in args.shape else list(dict.fromkeys(args.shape))
    report = loader_report(shapes, argv, args.workers, args.batch_size, args.batches, args.images)
    if args.out:
        write_json(args.out, report)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run(main))
