"""Merge several eval.py results into one ranked table, as the paper's Table 1.

    python scripts/compare.py runs/gp2_eval runs/midas_eval NAME=runs/other/summary.json
        [--alignment default|scale|scale_shift] [--out table.md]

Each RESULT is an eval.py OUT folder or its summary.json, optionally prefixed ``NAME=`` (default
name: the folder). Columns: each benchmark's headline metric (TUM δ, NYU δ, Sintel rel, DIW
WHDR, ETH3D rel, iBims rel, then others); the last column is the average rank over the rows
compared; rows are sorted by it, best first. A file that is not an eval.py summary.json is
refused in one line.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from gp2.cli import run
from gp2.evaluation import ALIGNMENTS
from gp2.evaluation.report import read_summary, results_table, write_text


def parse_result(item: str) -> tuple[str, Path]:
    """``NAME=PATH`` or ``PATH`` -> (row name, path)."""
    name, sep, path = item.partition("=")
    if not sep:
        path = item
        resolved = Path(path)
        name = (resolved.parent if resolved.suffix == ".json" else resolved).name
    return name, Path(path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("results", nargs="+", metavar="[NAME=]RESULT")
    choices = ("default", *(a.value for a in ALIGNMENTS))
    parser.add_argument(
        "--alignment", choices=choices, default="default", help="default: per output space"
    )
    parser.add_argument("--out", type=Path, help="also write the table here")
    args = parser.parse_args(argv)
    results = {}
    for item in args.results:
        name, path = parse_result(item)
        if name in results:
            raise ValueError(f"two results are named {name!r}; name them with NAME=PATH")
        results[name] = read_summary(path)
    table = results_table(results, alignment=args.alignment)
    if args.out is not None:
        write_text(args.out, table)
    print(table, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(run(main))
