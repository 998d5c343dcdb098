"""Forward+backward time of every registered loss, batched vs a per-image Python loop
(gp2.bench.losses), side by side in one run on the same inputs.

    python scripts/benchmark_losses.py                  # batch 24, 384x384, CPU
    python scripts/benchmark_losses.py --batch 4 --size 128 --repeats 2
"""

from __future__ import annotations

import argparse

import torch

from gp2.bench.losses import compare_losses, make_inputs
from gp2.cli import run
from gp2.losses import loss_names


def main(argv: list[str]) -> int:
    formatter = argparse.ArgumentDefaultsHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0], formatter_class=formatter)
    parser.add_argument("--batch", type=int, default=24)
    parser.add_argument("--size", type=int, default=384, help="square crop side in pixels")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs (median reported)")
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--losses", nargs="*", default=None, help="names (default: all)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    print(
        f"batch {args.batch}, {args.size}x{args.size}, CPU, {args.threads} thread(s), "
        f"median of {args.repeats}; forward+backward seconds"
    )
    print(f"{'loss':<16}{'batched s':>11}{'loop s':>10}{'loop/batched':>14}  same value  loop kind")
    inputs = make_inputs(args.batch, args.size)
    for name, batched, loop, same, kind in compare_losses(
        args.losses or loss_names(), inputs, args.repeats
    ):
        print(
            f"{name:<16}{batched:>11.3f}{loop:>10.3f}{loop / batched:>13.2f}x  {same!s:>10}  {kind}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(run(main))
