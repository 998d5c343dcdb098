"""Render procedural scenes to disk in the layout the ``synthetic`` adapter reads.

    python scripts/make_synthetic.py --out data/synthetic --num 1000 --size 128 128 --seed 0 \\
        --kinds indoor outdoor [--stereo] [--split train] [--preset hard]

The layout and the writer are ``gp2.data.synthetic.make_synthetic`` (its module docstring).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from gp2.cli import run
from gp2.data.synthetic import KINDS, make_synthetic


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--out", type=Path, required=True, help="dataset folder to write")
    parser.add_argument("--num", type=int, required=True, help="number of scenes")
    parser.add_argument("--size", type=int, nargs=2, default=(128, 128), metavar=("H", "W"))
    parser.add_argument("--seed", type=int, default=0, help="base seed (with --split)")
    parser.add_argument("--kinds", nargs="+", default=list(KINDS), choices=KINDS)
    parser.add_argument("--split", default="train", choices=("train", "val", "test"))
    parser.add_argument("--stereo", action="store_true", help="also write the right view")
    parser.add_argument("--baseline", type=float, default=None, help="metres (default: auto)")
    parser.add_argument("--preset", default="default", help="scene preset: default | hard")
    example = '{"num_objects": [8, 20]}'
    parser.add_argument("--scene", type=json.loads, default=None, help=f"JSON, e.g. '{example}'")
    args = parser.parse_args(argv)
    path = make_synthetic(
        args.out, args.num, tuple(args.size), args.seed, tuple(args.kinds), args.split,
        args.stereo, args.baseline, args.preset, args.scene,
    )  # fmt: skip
    print(f"wrote {args.num} scenes and {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run(main))
