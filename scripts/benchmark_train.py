"""Training throughput: samples/s and the share of step time spent waiting for data.

    python scripts/benchmark_train.py --steps 10     # lite0_lrn, batch 24, 384², CPU (+ CUDA)
    # the demo recipe against another checkout's trainer (e.g. `git worktree add /tmp/main main`),
    # alternating runs, one subprocess each:
    python scripts/benchmark_train.py --model unet_small --batch-size 12 --size 32 --threads 1 \
        --device cpu --steps 300 --against /tmp/main --rounds 3

Runs the real ``Trainer`` (the demo config with the model, batch and crop overridden) on
procedurally rendered synthetic scenes, so rendering stands in for image decoding; raise
``--workers`` to overlap it with the step. The first step (warm-up) is not counted.
``--against`` times this tree's trainer and the other checkout's in alternating rounds (the
same script, ``PYTHONPATH`` pointing at each tree) and prints the ratio of their medians.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

from gp2.engine.trainer import Trainer
from gp2.experiments.demo import load_experiment


def benchmark(device: str, args: argparse.Namespace) -> dict[str, float]:
    """Train ``args.steps + 1`` steps on ``device``; figures over all but the first."""
    size = f"[{args.size},{args.size}]"
    with tempfile.TemporaryDirectory() as run_dir:
        overrides = [
            f"model.name={args.model}",
            f"train.batch_size={args.batch_size}",
            f"data.crop_size={size}",
            f"data.train.0.options.size={size}",
            f"data.num_workers={args.workers}",
            f"train.num_threads={args.threads}",
            f"train.max_steps={args.steps + 1}",
            f"train.run_dir={run_dir}",
            f"train.device={device}",
            f"train.precision={args.precision if device == 'cuda' else 'fp32'}",
            "train.resume=never",
            "train.save_every=0",
            "train.image_every=0",
            "train.progress=false",
            "eval.sets=[]",
        ]
        trainer = Trainer(load_experiment(args.config, overrides)[0])
        trainer.fit()
    threads = torch.get_num_threads()
    timed = trainer.timings[1:]
    total_s = sum(step for _, step in timed)
    wait_s = sum(wait for wait, _ in timed)
    samples = args.batch_size * len(timed)
    return {
        "samples_per_s": samples / total_s,
        "data_wait_share": wait_s / total_s,
        "compute_samples_per_s": samples / max(total_s - wait_s, 1e-9),
        "step_ms": 1000 * total_s / len(timed),
        "compute_ms": 1000 * (total_s - wait_s) / len(timed),
        "threads": threads,
    }


def compare(args: argparse.Namespace, argv: list[str]) -> None:
    """Alternate runs of this tree's trainer and ``args.against``'s; medians and their ratio."""
    trees = {"this": Path(__file__).resolve().parents[1], "against": Path(args.against).resolve()}
    passed = [a for a in argv if not a.startswith("--against") and a != args.against]
    runs: dict[str, list[dict[str, float]]] = {name: [] for name in trees}
    for round_index in range(args.rounds):
        for name, tree in trees.items():
            env = {**os.environ, "PYTHONPATH": str(tree)}
            command = [sys.executable, __file__, *passed, "--json"]
            out = subprocess.run(command, env=env, check=True, capture_output=True, text=True)
            runs[name].append(json.loads(out.stdout.strip().splitlines()[-1]))
            r = runs[name][-1]
            print(
                f"round {round_index + 1}: {name:<8}{r['step_ms']:9.2f} ms/step, "
                f"{r['compute_ms']:9.2f} without the data wait ({tree})"
            )
    for key in ("step_ms", "compute_ms"):
        this, against = (statistics.median(r[key] for r in runs[n]) for n in trees)
        print(f"median {key}: this {this:.2f}, against {against:.2f}; ratio {this / against:.3f}")


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=10, help="timed steps (after 1 warm-up)")
    parser.add_argument("--model", default="lite0_lrn")
    parser.add_argument("--batch-size", type=int, default=24)
    parser.add_argument("--size", type=int, default=384, help="square crop side, pixels")
    parser.add_argument("--workers", type=int, default=0, help="data loader workers")
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: default)")
    parser.add_argument("--precision", default="bf16", help="autocast on CUDA (CPU: fp32)")
    parser.add_argument("--config", default="demo_synthetic")
    parser.add_argument("--device", choices=["all", "cpu", "cuda"], default="all")
    parser.add_argument("--against", help="another checkout to time in alternating rounds")
    parser.add_argument("--rounds", type=int, default=3, help="rounds of --against")
    parser.add_argument("--json", action="store_true", help="one JSON line per device")
    args = parser.parse_args(argv)
    if args.against:
        compare(args, argv)
        return
    devices = ["cpu", "cuda"] if args.device == "all" else [args.device]
    devices = [d for d in devices if d == "cpu" or torch.cuda.is_available()]
    if args.json:
        for device in devices:
            print(json.dumps({"device": device, **benchmark(device, args)}))
        return
    print(
        f"{args.model}, batch {args.batch_size}, {args.size}x{args.size}, {args.workers} workers, "
        f"{args.steps} timed steps"
    )
    print(
        f"{'device':<8}{'threads':>8}{'samples/s':>11}{'data wait':>11}"
        f"{'compute-only/s':>16}{'ms/step':>10}"
    )
    for device in devices:
        r = benchmark(device, args)
        print(
            f"{device:<8}{r['threads']:>8}{r['samples_per_s']:>11.2f}{r['data_wait_share']:>10.1%}"
            f"{r['compute_samples_per_s']:>16.2f}{r['step_ms']:>10.0f}"
        )


if __name__ == "__main__":
    main()
