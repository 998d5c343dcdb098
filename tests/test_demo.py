"""The demo experiment: parallel runs equal sequential ones, its JSON schema, its checks."""

from __future__ import annotations

import json

import pytest

from gp2.experiments.demo import (
    DemoConfig,
    format_results,
    load_experiment,
    run_experiment,
    seed_spread_note,
    target_checks,
)

TINY = [
    "train.max_steps=6",
    "train.save_every=6",
    "train.image_every=0",
    "train.progress=false",
    "data.train.0.options.num=24",
    "eval.sets.0.options.num=3",
]


def _run(tmp_path, parallel: bool):
    flag = "true" if parallel else "false"
    cfg, demo = load_experiment(
        "demo_synthetic", [*TINY, f"train.run_dir={tmp_path}", f"demo.parallel={flag}"]
    )
    return cfg, demo, run_experiment(cfg, demo)


def test_parallel_runs_equal_sequential_runs_and_write_the_results_json(tmp_path):
    *_, sequential = _run(tmp_path / "seq", parallel=False)
    cfg, demo, parallel = _run(tmp_path / "par", parallel=True)
    assert list(parallel) == ["gp2", "utss_only"]
    for label in parallel:  # separate processes, same seeds: the same numbers to the bit
        assert parallel[label]["metrics"] == sequential[label]["metrics"]
    table = json.loads((tmp_path / "par" / "demo_results.json").read_text())
    keys = {"uts_delta1_err", "affine_delta1_err", "shift_cost", "right_angle_err_deg"}
    assert set(table) == {"gp2", "utss_only"}
    assert all(set(row) == keys | {"seconds"} and row["seconds"] > 0 for row in table.values())
    first = parallel["gp2"]["metrics"]["synthetic_test"]
    assert table["gp2"]["uts_delta1_err"] == first["scale"]["delta1_err"]
    assert table["gp2"]["shift_cost"] == first["extra"]["shift_cost"]
    text = format_results(parallel, demo)
    assert text.count("synthetic_test") == 2 and text.count("PASS") + text.count("FAIL") == 3


def _table(gp2_delta, affine, gp2_shift, utss_delta, utss_shift):
    row = dict(right_angle_err_deg=1.0, seconds=1.0)
    return {
        "gp2": dict(row, uts_delta1_err=gp2_delta, affine_delta1_err=affine,
                    shift_cost=gp2_shift),
        "utss_only": dict(row, uts_delta1_err=utss_delta, affine_delta1_err=affine,
                          shift_cost=utss_shift),
    }  # fmt: skip


def test_target_checks_pass_and_fail_on_their_thresholds():
    demo = DemoConfig(max_scale_delta1_err=0.08, max_affine_delta1_err=0.05, min_shift_err_ratio=5)
    lines = target_checks(_table(0.08, 0.051, 0.1, 0.3, 0.5), demo)
    assert [line.split(":")[0] for line in lines] == ["PASS", "FAIL", "PASS"]
    assert "5.00x" in lines[2]
    assert target_checks(_table(0.0801, 0.05, 0.1, 0.3, 0.4999), demo)[0].startswith("FAIL")
    assert target_checks(_table(0.0801, 0.05, 0.1, 0.3, 0.4999), demo)[2].startswith("FAIL")


@pytest.mark.parametrize(("gap", "verdict"), [(0.1, "beyond"), (0.09, "within")])
def test_seed_spread_note_uses_two_standard_errors_of_a_difference(gap, verdict):
    # std 0.03 and 0.04 per run: a difference of two single runs has std 0.05; 2 SE = 0.1.
    table = _table(0.1, 0.05, 0.1, 0.1 + gap + 1e-9 * (verdict == "beyond"), 0.5)
    note = seed_spread_note(table, "gp2", "utss_only", {"gp2": 0.03, "utss_only": 0.04})
    assert f"is {verdict} 2x the seed spread" in note and "(0.0500" in note
    assert seed_spread_note(table, "gp2", "utss_only", {}) == ""
