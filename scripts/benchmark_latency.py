"""Latency of the depth models, as in the paper's table: 384x384, batch 1, N runs after warm-up.

    python scripts/benchmark_latency.py [--runs 100] [--warmup 10] [--models lite0_lrn b5_lrn]
        [--devices cpu cuda] [--threads N] [--compile]

For every model and device it times, side by side in one process:
- ``eager``: the plain module as the official code runs it (NCHW, ``torch.no_grad``);
- ``fast``: ``gp2.models.inference.optimize_for_inference`` (BN folded into convs,
  channels_last) under ``torch.inference_mode``; with ``--compile`` also ``torch.compile`` of it.
Prints the median ms, the fast/eager speed-up, the largest |fast - eager| output difference and,
when LeReS models are registered, the paper's cross-model ratios (GPU: Lite0/LeReS 0.25,
B5/LeReS 0.78, LeReS/LeReS+PCM 0.22).
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from collections.abc import Callable

import torch
from torch import Tensor, nn

from gp2.models import build_model, model_names
from gp2.models.inference import optimize_for_inference

PAPER_RATIOS = {
    ("lite0_lrn", "leres_resnext101"): 0.25,
    ("b5_lrn", "leres_resnext101"): 0.78,
    ("leres_resnext101", "leres_pcm"): 0.22,
}


def time_interleaved(
    fns: dict[str, Callable[[], Tensor]], runs: int, warmup: int, device: torch.device
) -> dict[str, float]:
    """Median wall time in ms of each ``fns[k]()``, after ``warmup`` untimed calls each.

    The variants take turns run by run, so load from other processes on a shared machine hits
    them alike and their ratios stay meaningful even when the absolute times do not.
    """
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(runs):
        for key, fn in fns.items():
            _sync(device)
            start = time.perf_counter()
            fn()
            _sync(device)
            times[key].append((time.perf_counter() - start) * 1e3)
    return {k: statistics.median(v) for k, v in times.items()}


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def variants(model: nn.Module, compile_fast: bool) -> dict[str, tuple[nn.Module, Callable]]:
    """name -> (module, grad-mode context) for every variant to time."""
    eager = model.eval()
    if hasattr(eager, "channels_last"):
        eager.channels_last = False
    fast = optimize_for_inference(model)
    out = {"eager": (eager, torch.no_grad), "fast": (fast, torch.inference_mode)}
    if compile_fast:
        out["compiled"] = (torch.compile(fast), torch.inference_mode)
    return out


def benchmark_model(name: str, device: torch.device, args: argparse.Namespace) -> dict[str, float]:
    model = build_model(name).to(device)
    image = torch.rand(1, 3, args.size, args.size, device=device)
    runs = {}
    for label, (module, context) in variants(model, args.compile).items():
        runs[label] = _in_context(module, context, image)
    results = time_interleaved(runs, args.runs, args.warmup, device)
    reference = runs["eager"]().float()
    for label, fn in runs.items():
        results[f"{label}_maxdiff"] = (fn().float() - reference).abs().max().item()
    return results


def _in_context(module: nn.Module, context: Callable, image: Tensor) -> Callable[[], Tensor]:
    def run() -> Tensor:
        with context():
            return module(image)

    return run


def describe(device: torch.device) -> str:
    if device.type == "cuda":
        return f"cuda: {torch.cuda.get_device_name(device)}"
    return f"cpu: {_cpu_name()}, {torch.get_num_threads()} thread(s)"


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def print_table(device: torch.device, table: dict[str, dict[str, float]]) -> None:
    print(f"\n{describe(device)}; torch {torch.__version__}")
    labels = [k for k in next(iter(table.values())) if not k.endswith("_maxdiff")]
    header = "model".ljust(20) + "".join(f"{k + ' ms':>14}" for k in labels)
    print(header + f"{'speed-up':>10}{'max|diff|':>11}")
    for name, r in table.items():
        row = name.ljust(20) + "".join(f"{r[k]:14.1f}" for k in labels)
        best = min(r[k] for k in labels if k != "eager")
        diff = max(r[f"{k}_maxdiff"] for k in labels)
        print(row + f"{r['eager'] / best:9.2f}x{diff:11.1e}")
    for (a, b), paper in PAPER_RATIOS.items():
        if a in table and b in table:
            ours = table[a]["fast"] / table[b]["fast"]
            print(f"ratio {a}/{b}: {ours:.2f} (fast path; paper, GPU: {paper:.2f})")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default_models = [n for n in ("lite0_lrn", "b5_lrn") if n in model_names()]
    default_models += [n for n in model_names() if n.startswith("leres")]
    parser.add_argument("--models", nargs="+", default=default_models)
    parser.add_argument("--devices", nargs="+", default=None, help="default: cpu (+ cuda)")
    parser.add_argument("--runs", type=int, default=100)
    parser.add_argument("--warmup", type=int, default=10)
    parser.add_argument("--size", type=int, default=384)
    parser.add_argument("--threads", type=int, default=None, help="CPU threads (torch default)")
    parser.add_argument("--compile", action="store_true", help="also time torch.compile(fast)")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    devices = args.devices or ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    for device in map(torch.device, devices):
        table = {}
        for name in args.models:
            table[name] = benchmark_model(name, device, args)
            print(f"  {name} on {device}: " + ", ".join(
                f"{k} {v:.1f} ms" for k, v in table[name].items() if not k.endswith("maxdiff")
            ), flush=True)  # fmt: skip
        print_table(device, table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
