"""The latency guard (gp2.bench.guard): which ratios it guards, when one fails, and the script's
exit code, as ``scripts/benchmark_latency.py --guard`` runs it. Whether the default path IS the
fast layout is test_inference_layout.py's (deterministic); the guard measures its speed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gp2.bench.guard import check, guard_ratios, guard_run, run_defaults

ROOT = Path(__file__).resolve().parents[1]


def _ms(**medians: float) -> dict:
    return {mode: {"median_ms": ms} for mode, ms in medians.items()}


def test_the_guarded_ratios_are_reference_times_over_the_default_path():
    results = {
        "lite0_lrn": _ms(default=100.0, fast=80.0, official=250.0),
        "b5_lrn": _ms(default=400.0, fast=360.0),
        "leres_resnext101": _ms(default=2000.0, fast=1500.0),
    }
    assert guard_ratios(results) == pytest.approx({
        "lite0_lrn default vs fast": 0.8,
        "lite0_lrn default vs official": 2.5,
        "b5_lrn default vs fast": 0.9,
        "leres_resnext101 default vs fast": 0.75,
        "lite0_lrn default vs leres_resnext101 default": 20.0,
        "b5_lrn default vs leres_resnext101 default": 5.0,
    })  # fmt: skip


def _record(cpu: str, ratios: dict[str, float]) -> dict:
    return {"machine": {"cpu": cpu}, "tolerance": 0.15, "guard_ratios": ratios}


def test_a_drop_beyond_the_tolerance_fails_one_line_per_ratio():
    baseline = _record("A", {"a": 1.0, "b": 2.0, "c": 3.0, "official": 1.5})
    run = _record("A", {"a": 0.86, "b": 1.68, "c": 4.0, "new": 1.0})  # -14 %, -16 %, +33 %
    lines, passed = check(baseline, run)
    assert not passed
    assert lines == [
        "PASS a: 0.86 (baseline 1.00, -14 %; fails below -15 %)",
        "FAIL b: 1.68 (baseline 2.00, -16 %; fails below -15 %)",
        "PASS c: 4.00 (baseline 3.00, +33 %; fails below -15 %)",
        "skip official: not in this run",
        "skip new: not in the baseline",
    ]
    lines, passed = check(baseline, _record("A", {"a": 1.0, "b": 1.71, "c": 3.0}))  # -14.5 %
    assert passed and [line.split(":")[0] for line in lines] == [
        "PASS a", "PASS b", "PASS c", "skip official"]  # fmt: skip
    lines, _ = check(baseline, _record("B", {"a": 1.0}))
    assert lines[0].startswith("note: the baseline ran on A, this run on B")


def test_a_guard_run_repeats_the_baseline_settings():
    baseline = {"models": {"tiny_lrn": {}}, "settings": {"size": 32, "runs": 3, "warmup": 0},
                "machine": {"threads": 1}}  # fmt: skip
    assert run_defaults(baseline, False) == {"models": ["tiny_lrn"], "threads": 1, "size": 32,
                                             "runs": 3, "warmup": 0}  # fmt: skip
    assert run_defaults(None, True)["runs"] == 5 and run_defaults(None, False)["runs"] == 10


@pytest.mark.parametrize("scale, code", [(0.25, 0), (4.0, 1)])
def test_the_script_exits_nonzero_when_a_ratio_fell_below_the_baseline(
    tmp_path, scale, code, commands
):
    # A real baseline of a tiny model, its ratio then divided by 4 (the rerun must pass) or
    # multiplied by 4 (as if the default path had been 4x faster when the baseline was made: the
    # rerun must fail), far beyond the timing noise of a tiny model.
    baseline = guard_run([], ["tiny_lrn"], size=32, runs=5, warmup=1)
    baseline["guard_ratios"] = {k: v * scale for k, v in baseline["guard_ratios"].items()}
    path = tmp_path / "baseline.json"
    path.write_text(json.dumps(baseline))
    done = commands.run(["scripts/benchmark_latency.py", "--guard", "--baseline", str(path)], ROOT)
    assert done.returncode == code, done.stderr
    verdicts = [line for line in done.stdout.splitlines() if line.startswith(("PASS", "FAIL"))]
    assert len(verdicts) == 1 and verdicts[0].startswith(("PASS", "FAIL")[code])
    assert verdicts[0].startswith(f"{('PASS', 'FAIL')[code]} tiny_lrn default vs fast: ")
