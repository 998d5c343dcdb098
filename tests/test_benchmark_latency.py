"""The latency benchmark (gp2.bench.latency) on tiny models: one round-robin run, its JSON, the
official record carried over, and the script as a user types it."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from gp2.bench.latency import DEFAULT_MODES, check_modes, latency_report, modes_table
from gp2.bench.official import official_models, official_source
from gp2.bench.timing import summarize
from gp2.fileio import write_json
from gp2.models.pcm import load_pcm
from gp2.tables import TABLES

ROOT = Path(__file__).resolve().parents[1]
TINY = {"size": 32, "runs": 3, "warmup": 1}


def test_one_interleaved_run_times_every_mode_and_keeps_the_official_record(tmp_path):
    timings = {"official_eager_ms": 3, "gp2_eager_ms": 2, "gp2_fast_ms": 1}
    record = {"date": "2026-12-16", "machine": "m", "settings": "s", "source": "a note",
              "models": {"tiny_lrn": timings}}  # fmt: skip
    models = ["tiny_lrn", "small_lrn"]
    data = latency_report(models, ["--x"], previous={"official_record": record}, **TINY)
    assert data["official_record"] == record
    assert data["command"] == "python scripts/benchmark_latency.py --x"
    assert data["settings"] == {"size": 32, "batch": 1, "runs": 3, "warmup": 1,
                                "modes": list(DEFAULT_MODES)}  # fmt: skip
    for name in models:
        modes = data["models"][name]
        assert set(modes) == set(DEFAULT_MODES)
        for stats in modes.values():
            assert len(stats["runs_ms"]) == 3 and len(stats["warmup_ms"]) == 1
            assert stats["q1_ms"] <= stats["median_ms"] <= stats["q3_ms"]
        # Every mode computes eager's map: NHWC (default) and BN folding round differently.
        assert "max_abs_diff" not in modes["eager"]
        for mode in ("default", "fast", "fast_alt"):
            assert modes[mode]["max_abs_diff"] < 1e-5, (name, mode)
        fast, alt = modes["fast"], modes["fast_alt"]
        assert fast["build_s"] > 0 and not fast["frozen_graph"]  # neither asks for a graph
        assert alt["frozen_graph"] and list(alt["frozen_graph_build_s"]) == ["1x3x32x32"]
        assert alt["build_s"] >= alt["frozen_graph_build_s"]["1x3x32x32"]
        ratios = data["ratios"]
        speedup = modes["eager"]["median_ms"] / modes["fast"]["median_ms"]
        assert ratios["speedup_fast_vs_eager"][name] == pytest.approx(speedup)
        speedup = modes["eager"]["median_ms"] / modes["default"]["median_ms"]
        assert ratios["speedup_default_vs_eager"][name] == pytest.approx(speedup)
    assert data["pcm_weights"] == "PCM's own init"
    # The tables read what the benchmark writes.
    write_json(tmp_path / "latency.json", data)
    table = TABLES.get("latency")(tmp_path)
    assert "| eager ms [IQR] | default ms [IQR] | default/eager |" in table
    assert table.count("\n| tiny_lrn | ") == 1 and "| small_lrn | " in table
    assert "| 3† |" in table and "tiny_lrn official 3 ms vs gp2 eager 2 / fast 1 ms" in table
    table = modes_table("latency.json")(tmp_path)
    assert "| model | default ms [IQR] | eager ms [IQR] | fast ms [IQR] |" in table
    assert "max abs diff default vs eager" in table


def test_summarize_quartiles_and_refusals(tmp_path):
    stats = summarize([1.0, 2.0, 3.0, 4.0, 5.0])
    assert (stats["q1_ms"], stats["median_ms"], stats["q3_ms"], stats["iqr_ms"]) == (2, 3, 4, 2)
    with pytest.raises(ValueError, match="unknown --modes.*choose from"):
        check_modes(["default", "slow"])
    with pytest.raises(ValueError, match="fast_alt needs fast"):
        check_modes(["fast_alt"])
    with pytest.raises(ValueError, match="at least 2 timed rounds"):
        latency_report(["tiny_lrn"], [], size=32, runs=1, warmup=0)
    with pytest.raises(FileNotFoundError, match="geometry-preserving-de"):
        official_models(tmp_path)
    with pytest.raises(FileNotFoundError, match="missing.pt.*does not exist"):
        load_pcm(tmp_path / "missing.pt")


def test_official_checkout_missing_a_dependency_is_a_one_line_error(tmp_path):
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "__init__.py").write_text("import gp2_test_absent_dependency\n")
    with pytest.raises(FileNotFoundError, match="needs 'gp2_test_absent_dependency'.*PYTHONPATH"):
        official_models(tmp_path)
    source = official_source(tmp_path)
    assert source["path"] == str(tmp_path) and source["commit"] is None  # not a git checkout


def test_the_script_writes_its_json_and_keeps_the_record_already_there(tmp_path):
    out = tmp_path / "latency.json"
    out.write_text(json.dumps({"official_record": {"date": "2026-12-16"}}))
    argv = ["--models", "tiny_lrn", "--modes", "default", "eager", "--size", "32", "--runs", "2",
            "--warmup", "0", "--json", str(out)]  # fmt: skip
    done = subprocess.run([sys.executable, "scripts/benchmark_latency.py", *argv], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    data = json.loads(out.read_text())
    assert data["official_record"] == {"date": "2026-12-16"}
    assert set(data["models"]["tiny_lrn"]) == {"default", "eager"}
    assert "speedup_default_vs_eager tiny_lrn" in done.stdout and f"wrote {out}" in done.stdout


# The official code as a tool, never part of this repository: a geometry-preserving-de checkout
# whose requirements import (geffnet 0.9.8, segmentation_models_pytorch 0.1.0 ...) and whose
# ImageNet files its factories load sit in the torch hub cache (the weights do not matter here:
# the benchmark copies the official model's weights onto gp2's).
OFFICIAL = os.environ.get("GP2_OFFICIAL_PATH")
OFFICIAL_IMPORTABLE = all(
    importlib.util.find_spec(name) is not None
    for name in ("geffnet", "segmentation_models_pytorch")
)


@pytest.mark.skipif(
    not (OFFICIAL and OFFICIAL_IMPORTABLE),
    reason="set GP2_OFFICIAL_PATH to a SamsungLabs/geometry-preserving-de checkout and make "
    "geffnet and segmentation_models_pytorch importable (docs: README, latency)",
)
def test_official_lite0_runs_in_the_same_loop_and_equals_gp2_eager():
    settings = {"size": 64, "runs": 2, "warmup": 0}
    data = latency_report(["lite0_lrn"], [], official=Path(OFFICIAL), **settings)
    official = data["models"]["lite0_lrn"]["official"]
    assert len(official["runs_ms"]) == 2
    # The same weights through the official GridNet: its negated log-disparity is gp2's output.
    assert official["max_abs_diff"] < 1e-5
    ratio = data["ratios"]["official_over_gp2_eager"]["lite0_lrn"]
    assert ratio == pytest.approx(
        official["median_ms"] / data["models"]["lite0_lrn"]["eager"]["median_ms"]
    )
    source = data["official_source"]
    assert source["path"] == OFFICIAL and {"geffnet", "segmentation_models_pytorch"} <= set(
        source["dependencies"]
    )
