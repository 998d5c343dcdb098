"""The one machine record of every benchmark JSON (gp2.bench.machine), and the reader that
brings the older layouts into it without losing a value."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import torch

from gp2.bench.machine import CPU_FLAGS, cpuinfo, header, machine, read_machine

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"
BENCHMARK_FILES = ["latency.json", "latency_baseline.json", "latency_layout.json",
                   "latency_layout_leres.json", "leres_fast_options.json", "loader.json",
                   "preprocess_scaling.json", "preprocess_scaling_idle.json",
                   "preprocess_scaling_long.json", "preprocess_scaling_repeat.json"]  # fmt: skip


def test_the_record_names_the_cpu_its_features_and_the_software():
    record = machine()
    assert set(record) == {"platform", "cpu", "cpu_count", "cpu_flags", "torch_cpu_capability",
                           "nnpack", "threads", "python", "torch", "timm", "numpy", "opencv",
                           "device"}  # fmt: skip
    assert list(record["cpu_flags"]) == list(CPU_FLAGS)
    assert record["threads"] == torch.get_num_threads() and record["device"] == "cpu"
    if hasattr(os, "sched_getaffinity"):
        assert record["cpu_count"] == len(os.sched_getaffinity(0))
    head = header("benchmark_x.py", ["--out", "a b.json"])
    assert head["command"] == "python scripts/benchmark_x.py --out 'a b.json'"
    assert list(head) == ["machine", "date", "command"] and head["date"].endswith("+00:00")


def test_cpuinfo_reads_the_first_processor(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nmodel name\t: Xeon X\nflags\t\t: fpu avx2 amx_bf16\n\n"
                    "processor\t: 1\nmodel name\t: other\nflags\t\t: fpu\n")  # fmt: skip
    assert cpuinfo(info) == ("Xeon X", {"fpu", "avx2", "amx_bf16"})
    name, flags = cpuinfo(tmp_path / "absent")
    assert name and flags == set()


def test_older_layouts_read_into_the_one_record_with_every_value_kept():
    preprocess = {"machine": {"platform": "p", "processor": "EPYC", "cpu_count": 2}}
    assert read_machine(preprocess) == {"platform": "p", "cpu": "EPYC", "cpu_count": 2}
    options = {"machine": {"cpu": "EPYC", "threads": 1},
               "cpu_flags": {"avx2": True, "amx_bf16": False, "torch_cpu_capability": "AVX2",
                             "nnpack": True}}  # fmt: skip
    assert read_machine(options) == {"cpu": "EPYC", "threads": 1, "torch_cpu_capability": "AVX2",
                                     "nnpack": True,
                                     "cpu_flags": {"avx2": True, "amx_bf16": False}}  # fmt: skip
    current = {"machine": machine()}
    assert read_machine(current) == current["machine"]


@pytest.mark.parametrize("name", BENCHMARK_FILES)
def test_the_committed_benchmark_files_hold_the_one_layout(name):
    data = json.loads((RESULTS / name).read_text(encoding="utf-8"))
    assert read_machine(data) == data["machine"] and "cpu_flags" not in data
    assert {"platform", "cpu", "cpu_count", "torch"} <= set(data["machine"])
