"""Training throughput: samples/s and the share of step time spent waiting for data, through the
real ``Trainer`` on procedurally rendered synthetic scenes (rendering stands in for image
decoding; more loader workers overlap it with the step). The first step (warm-up) is not
counted. :func:`compare` times this tree's trainer against another checkout's in alternating
rounds, one subprocess each, and prints the ratio of their medians.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

import torch

from gp2.config import Config, with_overrides
from gp2.engine.trainer import Trainer


def train_benchmark(
    cfg: Config,
    device: str,
    model: str,
    batch_size: int,
    size: int,
    steps: int,
    workers: int = 0,
    threads: int = 0,
    precision: str = "bf16",
) -> dict[str, float]:
    """Train ``steps + 1`` steps of ``cfg`` with ``model``, ``batch_size`` and ``size``² crops
    on ``device`` (``precision`` autocast on CUDA, fp32 on CPU); figures over all but the first
    step: samples/s, the data-wait share, compute-only samples/s, ms per step."""
    crop = f"[{size},{size}]"
    with tempfile.TemporaryDirectory() as run_dir:
        overrides = [
            f"model.name={model}",
            f"train.batch_size={batch_size}",
            f"data.crop_size={crop}",
            f"data.train.0.options.size={crop}",
            f"data.num_workers={workers}",
            f"train.num_threads={threads}",
            f"train.max_steps={steps + 1}",
            f"train.run_dir={run_dir}",
            f"train.device={device}",
            f"train.precision={precision if device == 'cuda' else 'fp32'}",
            "train.resume=never",
            "train.save_every=0",
            "train.image_every=0",
            "train.progress=false",
            "eval.sets=[]",
        ]
        trainer = Trainer(with_overrides(cfg, overrides))
        trainer.fit()
    timed = trainer.timings[1:]
    total_s = sum(step for _, step in timed)
    wait_s = sum(wait for wait, _ in timed)
    samples = batch_size * len(timed)
    return {
        "samples_per_s": samples / total_s,
        "data_wait_share": wait_s / total_s,
        "compute_samples_per_s": samples / max(total_s - wait_s, 1e-9),
        "step_ms": 1000 * total_s / len(timed),
        "compute_ms": 1000 * (total_s - wait_s) / len(timed),
        "threads": torch.get_num_threads(),
    }


def compare(script: Path, argv: Sequence[str], against: Path, rounds: int) -> list[str]:
    """Alternate ``rounds`` runs of ``script argv --json`` with this tree's ``gp2`` and with
    ``against``'s on ``PYTHONPATH``; one line per run, then the medians and their ratio."""
    trees = {"this": Path(__file__).resolve().parents[2], "against": Path(against).resolve()}
    runs: dict[str, list[dict[str, float]]] = {name: [] for name in trees}
    lines = []
    for round_index in range(rounds):
        for name, tree in trees.items():
            env = {**os.environ, "PYTHONPATH": str(tree)}
            command = [sys.executable, str(script), *argv, "--json"]
            out = subprocess.run(command, env=env, check=True, capture_output=True, text=True)
            runs[name].append(json.loads(out.stdout.strip().splitlines()[-1]))
            r = runs[name][-1]
            lines.append(f"round {round_index + 1}: {name:<8}{r['step_ms']:9.2f} ms/step, "
                         f"{r['compute_ms']:9.2f} without the data wait ({tree})")  # fmt: skip
            print(lines[-1], flush=True)
    for key in ("step_ms", "compute_ms"):
        this, other = (statistics.median(r[key] for r in runs[n]) for n in trees)
        lines.append(
            f"median {key}: this {this:.2f}, against {other:.2f}; ratio {this / other:.3f}"
        )
    return lines


def table_lines(rows: dict[str, dict[str, float]]) -> list[str]:
    """Per device: threads, samples/s, data-wait share, compute-only samples/s, ms/step."""
    lines = [f"{'device':<8}{'threads':>8}{'samples/s':>11}{'data wait':>11}"
             f"{'compute-only/s':>16}{'ms/step':>10}"]  # fmt: skip
    for device, r in rows.items():
        lines.append(f"{device:<8}{r['threads']:>8}{r['samples_per_s']:>11.2f}"
                     f"{r['data_wait_share']:>10.1%}{r['compute_samples_per_s']:>16.2f}"
                     f"{r['step_ms']:>10.0f}")  # fmt: skip
    return lines
