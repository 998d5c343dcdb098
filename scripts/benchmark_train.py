"""Training throughput (gp2.bench.train): samples/s and the share of step time waiting for data.

    python scripts/benchmark_train.py --steps 10     # lite0_lrn, batch 24, 384², CPU (+ CUDA)
    # the demo recipe against another checkout's trainer (e.g. `git worktree add /tmp/main main`),
    # alternating runs, one subprocess each:
    python scripts/benchmark_train.py --model unet_small --batch-size 12 --size 32 --threads 1 \
        --device cpu --steps 300 --against /tmp/main --rounds 3
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from gp2.bench.train import compare, table_lines, train_benchmark
from gp2.cli import run
from gp2.experiments.demo import load_experiment


def main(argv: list[str]) -> int:
    formatter = argparse.ArgumentDefaultsHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=formatter)
    parser.add_argument("--steps", type=int, default=10, help="timed steps (after 1 warm-up)")
    parser.add_argument("--model", default="lite0_lrn")
    parser.add_argument("--batch-size", type=int, default=24)
    parser.add_argument("--size", type=int, default=384, help="square crop side, pixels")
    parser.add_argument("--workers", type=int, default=0, help="data loader workers")
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: default)")
    parser.add_argument("--precision", default="bf16", help="autocast on CUDA (CPU: fp32)")
    parser.add_argument("--config", default="demo_synthetic")
    parser.add_argument("--device", choices=["all", "cpu", "cuda"], default="all")
    parser.add_argument("--against", type=Path, help="another checkout to time in turns")
    parser.add_argument("--rounds", type=int, default=3, help="rounds of --against")
    parser.add_argument("--json", action="store_true", help="one JSON line per device")
    args = parser.parse_args(argv)
    if args.against:
        passed = [a for a in argv if not a.startswith("--against") and a != str(args.against)]
        print("\n".join(compare(Path(__file__), passed, args.against, args.rounds)[-2:]))
        return 0
    devices = ["cpu", "cuda"] if args.device == "all" else [args.device]
    devices = [d for d in devices if d == "cpu" or torch.cuda.is_available()]
    cfg = load_experiment(args.config)[0]
    options = {"model": args.model, "batch_size": args.batch_size, "size": args.size,
               "steps": args.steps, "workers": args.workers, "threads": args.threads,
               "precision": args.precision}  # fmt: skip
    rows = {}
    for device in devices:
        rows[device] = train_benchmark(cfg, device, **options)
        if args.json:
            print(json.dumps({"device": device, **rows[device]}))
    if not args.json:
        print(f"{args.model}, batch {args.batch_size}, {args.size}x{args.size}, "
              f"{args.workers} workers, {args.steps} timed steps")  # fmt: skip
        print("\n".join(table_lines(rows)))
    return 0


if __name__ == "__main__":
    raise SystemExit(run(main))
