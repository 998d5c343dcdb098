"""What the shift cost reads on the demo's rooms: a pure shift against a depth-range compression
of the same scale-only error, with and without the slope in the null model, and under noise.

python scripts/shift_cost_properties.py                      # print the JSON
python scripts/shift_cost_properties.py --out docs/results/shift_cost.json
"""

from __future__ import annotations

import argparse
import json

from gp2.bench.machine import machine
from gp2.cli import run
from gp2.experiments.shift_metric import properties
from gp2.fileio import write_json
from gp2.provenance import git_commit


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--out", default=None, help="write the JSON here (default: print it)")
    args = parser.parse_args(argv)
    record = {**properties(), "commit": git_commit(), "machine": machine()}
    if args.out:
        write_json(args.out, record)
        print(f"wrote {args.out}")
    else:
        print(json.dumps(record, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(run(main))
