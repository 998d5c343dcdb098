"""What a benchmark ran on: ONE machine record, the header every benchmark JSON starts with, and
the reader that brings the records of older JSON layouts into this one.

The record (``machine`` in every ``docs/results`` benchmark JSON): ``platform``, ``cpu`` (the
model name), ``cpu_count`` (CPUs this process may use), ``cpu_flags`` (the features that decide
bf16, AMX and vector speed), ``torch_cpu_capability`` (the kernels torch dispatches to),
``nnpack`` (Winograd convs available), ``threads`` (torch's), the versions of python, torch,
timm, numpy and OpenCV, and ``device`` (with ``gpu`` on CUDA).
"""

from __future__ import annotations

import datetime
import os
import platform
import shlex
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import timm
import torch

CPU_FLAGS = ("avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16")
CPUINFO = Path("/proc/cpuinfo")


def cpuinfo(path: Path = CPUINFO) -> tuple[str, set[str]]:
    """The CPU's model name and feature flags (the first processor of ``/proc/cpuinfo``); off
    Linux, what ``platform`` knows and no flags."""
    name, flags = None, set()
    lines = path.read_text(encoding="utf-8").splitlines() if path.is_file() else []
    for line in lines:
        key, _, value = line.partition(":")
        if key.strip() == "model name" and name is None:
            name = value.strip()
        elif key.strip() == "flags" and not flags:
            flags = set(value.split())
    return name or platform.processor() or "unknown CPU", flags


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def machine(device: str | torch.device = "cpu") -> dict[str, Any]:
    """The machine record (see the module docstring) of this process, now."""
    cpu, flags = cpuinfo()
    record = {
        "platform": platform.platform(),
        "cpu": cpu,
        "cpu_count": usable_cpus(),
        "cpu_flags": {flag: flag in flags for flag in CPU_FLAGS},
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "nnpack": torch.backends.nnpack.is_available(),
        "threads": torch.get_num_threads(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "timm": timm.__version__,
        "numpy": np.__version__,
        "opencv": cv2.__version__,
        "device": str(device),
    }
    if torch.device(device).type == "cuda":
        record["gpu"] = torch.cuda.get_device_name(device)
    return record


def read_machine(data: Mapping[str, Any]) -> dict[str, Any]:
    """The machine record of a benchmark JSON ``data`` in this module's layout, from any layout
    the benchmarks wrote: ``processor`` (the preprocessing benchmark's name for ``cpu``) and a
    top-level ``cpu_flags`` with ``torch_cpu_capability`` and ``nnpack`` inside (the LeReS
    options run's) move into the record; every value is kept."""
    record = dict(data["machine"])
    if "processor" in record and "cpu" not in record:
        record = {"cpu" if key == "processor" else key: v for key, v in record.items()}
    flags = dict(data.get("cpu_flags") or {})
    for key in ("torch_cpu_capability", "nnpack"):
        if key in flags:
            record.setdefault(key, flags.pop(key))
    if flags:
        record.setdefault("cpu_flags", flags)
    return record


def loadavg() -> list[float] | None:
    """The machine's 1, 5 and 15 minute load averages (None where the OS has none)."""
    return [round(v, 2) for v in os.getloadavg()] if hasattr(os, "getloadavg") else None


def header(script: str, argv: Sequence[str], device: str | torch.device = "cpu") -> dict:
    """``machine``, ``date`` (UTC) and ``command`` (as typed: ``python scripts/<script> ...``),
    the first keys of every benchmark JSON."""
    return {
        "machine": machine(device),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "command": shlex.join(["python", f"scripts/{script}", *argv]),
    }
