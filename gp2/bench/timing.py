"""Wall-clock timing of callables side by side: every entry takes its turn in one round-robin
loop, so load from other processes on a shared machine hits them alike and their ratios come
from one run."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from typing import Any, TypeVar

import torch
from torch import Tensor

Runner = Callable[[], Tensor]
Key = TypeVar("Key")


def time_round_robin(
    fns: dict[Key, Runner],
    runs: int,
    warmup: int,
    device: torch.device,
    warmup_ms: dict[Key, list[float]] | None = None,
) -> dict[Key, list[float]]:
    """Wall times in ms of each ``fns[k]()``: ``warmup`` calls each (their times go to
    ``warmup_ms`` when given: a frozen graph builds and optimises itself in them), then ``runs``
    rounds in which every entry runs once, in turn (``runs >= 2``: the quartiles need two)."""
    if runs < 2:
        raise ValueError(f"runs={runs}: the quartiles need at least 2 timed rounds (--runs)")
    for key, fn in fns.items():
        for _ in range(warmup):
            start = time.perf_counter()
            fn()
            if warmup_ms is not None:
                warmup_ms.setdefault(key, []).append((time.perf_counter() - start) * 1e3)
    times: dict[Key, list[float]] = {k: [] for k in fns}
    for _ in range(runs):
        for key, fn in fns.items():
            _sync(device)
            start = time.perf_counter()
            fn()
            _sync(device)
            times[key].append((time.perf_counter() - start) * 1e3)
    return times


def summarize(times_ms: list[float]) -> dict[str, Any]:
    """Median, quartiles and IQR of one entry's times (ms), and the times themselves."""
    q1, median, q3 = statistics.quantiles(times_ms, n=4, method="inclusive")
    return {
        "median_ms": statistics.median(times_ms),
        "q1_ms": q1,
        "q3_ms": q3,
        "iqr_ms": q3 - q1,
        "runs_ms": [round(t, 2) for t in times_ms],
    }


def runner(
    module: Callable[[Tensor], Tensor],
    image: Tensor,
    context: Callable[[], AbstractContextManager],
    channels_last: bool | None = None,
) -> Runner:
    """``module(image)`` under ``context()``; with ``channels_last``, the module's layout switch
    set to it first (one module timed in both layouts, no copy)."""

    def run() -> Tensor:
        if channels_last is not None:
            module.channels_last = channels_last
        with context():
            return module(image)

    return run


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)
