"""The demo experiment: its three runs (parallel equal to sequential), the UTS-only reference's
data, the sealed test table and its JSON, and each check on its threshold."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import gp2.engine.tasks as tasks
import gp2.experiments.demo as demo_module
import gp2.experiments.sealed as sealed
from gp2.data import build_dataset
from gp2.experiments.demo import (
    DemoConfig,
    format_results,
    load_experiment,
    run_configs,
    run_experiment,
    seed_spread_checks,
    seed_stds,
    target_checks,
)

TINY = [
    "train.max_steps=6",
    "train.save_every=6",
    "train.image_every=0",
    "train.progress=false",
    "data.train.0.options.num=24",
    "eval.sets.0.options.num=3",
    "demo.test=tiny",
]
# A stand-in for docs/results/sealed_splits.json: the tests never score the real sealed scenes.
TINY_SEALED = {
    "splits": {
        "tiny": {
            "dataset": "synthetic",
            "split": "val",
            "seed": 7,
            "num": 4,
            "size": [32, 32],
            "kinds": ["indoor"],
            "preset": "simple",
            "claims": ["demo"],
        },
    },  # fmt: skip
    "claims": {"demo": {"frozen_commit": "f" * 40, "splits": ["tiny"]}},
}


@pytest.fixture
def tiny_sealed(tmp_path, monkeypatch):
    path = tmp_path / "sealed_splits.json"
    path.write_text(json.dumps(TINY_SEALED))
    monkeypatch.setattr(sealed, "SEALED_FILE", path)
    return path


def _run(tmp_path, parallel: bool):
    flag = "true" if parallel else "false"
    cfg, demo = load_experiment(
        "demo_synthetic", [*TINY, f"train.run_dir={tmp_path}", f"demo.parallel={flag}"]
    )
    return cfg, demo, run_experiment(cfg, demo)


def test_three_runs_in_parallel_equal_sequential_runs_and_the_json_holds_the_sealed_table(
    tmp_path, tiny_sealed
):
    *_, sequential = _run(tmp_path / "seq", parallel=False)
    cfg, demo, parallel = _run(tmp_path / "par", parallel=True)
    assert list(parallel) == ["gp2", "utss_only", "uts_only"]
    for label in parallel:  # separate processes, same seeds: the same numbers to the bit
        assert parallel[label]["metrics"] == sequential[label]["metrics"]
        assert parallel[label]["test_metrics"] == sequential[label]["test_metrics"]
        assert list(parallel[label]["test_metrics"]) == ["test:tiny"]
        assert parallel[label]["test_metrics"]["test:tiny"]["num_samples"] == 4
    record = json.loads((tmp_path / "par" / "demo_results.json").read_text())
    keys = {"scale_delta1_err", "scale_shift_delta1_err", "shift_cost", "scale_right_angle_err_deg"}
    assert set(record["runs"]) == {"gp2", "utss_only", "uts_only"}
    assert all(set(row) == keys | {"seconds"} and row["seconds"] > 0
               for row in record["runs"].values())  # fmt: skip
    # The table is the sealed split's (4 scenes), not the in-training validation's (3).
    sealed_gp2 = parallel["gp2"]["test_metrics"]["test:tiny"]
    assert record["runs"]["gp2"]["shift_cost"] == sealed_gp2["extra"]["shift_cost"]
    assert record["runs"]["gp2"]["scale_delta1_err"] == sealed_gp2["scale"]["delta1_err"]
    val_gp2 = parallel["gp2"]["metrics"]["synthetic_val"]
    assert record["runs"]["gp2"]["scale_delta1_err"] != val_gp2["scale"]["delta1_err"]
    evaluation = record["evaluation"]
    assert evaluation["table_split"] == "test:tiny"
    assert evaluation["validation_sets"][0]["split"] == "val"
    assert evaluation["sealed"]["splits"]["tiny"]["seed"] == 7
    assert evaluation["sealed"]["frozen_commit"] == "f" * 40
    assert evaluation["sealed"]["first_scored_utc"].endswith("+00:00")
    assert record["machine"]["cpu"] and record["wall_time_s"] > 0
    text = format_results(parallel, demo)
    assert text == record["printed"]
    assert text.count("synthetic_val") == 3 and text.count("test:tiny") == 3
    # 2 absolute targets, the reference ratio, the UTSS-only ratio, the 2 seed-spread lines.
    assert text.count("\nPASS") + text.count("\nFAIL") == 6, text


def test_a_rerun_completes_a_missing_record_and_otherwise_changes_nothing(tmp_path, tiny_sealed):
    cfg, demo, _ = _run(tmp_path, parallel=False)
    path = tmp_path / "demo_results.json"
    written = json.loads(path.read_text())
    path.unlink()  # as an error after training leaves it
    run_experiment(cfg, demo)
    completed = json.loads(path.read_text())
    assert completed["completed_from_finished_runs"] and not written["completed_from_finished_runs"]
    assert completed["runs"].keys() == written["runs"].keys()
    for label, row in written["runs"].items():  # the same models scored on the same split
        assert completed["runs"][label]["scale_delta1_err"] == row["scale_delta1_err"]
        assert completed["runs"][label]["shift_cost"] == row["shift_cost"]
    before = path.read_bytes()
    run_experiment(cfg, demo)
    assert path.read_bytes() == before


def test_a_rescore_scores_the_finished_runs_again_and_keeps_the_first_scoring_time(
    tmp_path, tiny_sealed, monkeypatch
):
    cfg, demo, trained = _run(tmp_path, parallel=False)
    path = tmp_path / "demo_results.json"
    first = json.loads(path.read_text())
    # A changed metric, as a rescore follows: every shift cost doubles.
    monkeypatch.setattr(demo_module, "utc_now", lambda: "2999-01-01T00:00:00+00:00")
    real_evaluate = demo_module.evaluate_model

    def doubled(*args, **kwargs):
        summary = real_evaluate(*args, **kwargs)
        summary["extra"]["shift_cost"] *= 2
        return summary

    monkeypatch.setattr(demo_module, "evaluate_model", doubled)
    monkeypatch.setattr(tasks, "evaluate_model", doubled)
    run_experiment(cfg, demo)
    assert json.loads(path.read_text()) == first  # without demo.rescore: nothing is scored
    cfg, demo = load_experiment(
        "demo_synthetic",
        [*TINY, f"train.run_dir={tmp_path}", "demo.parallel=false", "demo.rescore=true"],
    )
    rescored = run_experiment(cfg, demo)
    again = json.loads(path.read_text())
    for label, result in trained.items():  # the validation rows are scored again too
        val = result["metrics"]["synthetic_val"]
        val_again = rescored[label]["metrics"]["synthetic_val"]
        assert val_again["extra"]["shift_cost"] == 2 * val["extra"]["shift_cost"]
        assert val_again["scale"] == val["scale"]
    for label, row in first["runs"].items():  # the same models, the new metric
        assert again["runs"][label]["shift_cost"] == 2 * row["shift_cost"]
        assert again["runs"][label]["scale_delta1_err"] == row["scale_delta1_err"]
    sealed_first, sealed_again = first["evaluation"]["sealed"], again["evaluation"]["sealed"]
    assert sealed_again["first_scored_utc"] == sealed_first["first_scored_utc"]
    assert sealed_again["last_scored_utc"] == "2999-01-01T00:00:00+00:00"
    assert again["rescored"] and not first["rescored"]


def test_the_demo_reads_its_seed_spread_from_the_committed_ablation():
    _, demo = load_experiment("demo_synthetic")
    stds = seed_stds(demo)
    cells = json.loads(Path(demo.seed_spread).read_text())["cells"]
    assert set(stds) == set(demo.seed_cells)
    for label, cell in demo.seed_cells.items():
        for key in ("scale_delta1_err", "scale_shift_delta1_err"):
            assert stds[label][key] == cells[cell]["metrics"]["indoor"][key]["std"] > 0


def test_the_reference_run_trains_on_the_same_scenes_all_served_as_uts():
    cfg, demo = load_experiment("demo_synthetic", ["data.train.0.options.num=40"])
    configs = run_configs(cfg, demo)
    reference, main = configs["uts_only"], configs["gp2"]
    assert reference.loss.name == "uts_only" and reference.train.run_dir.endswith("uts_only")

    def build(run_cfg):
        spec = run_cfg.data.train[0]
        return build_dataset(spec.name, None, "train", **spec.options)

    ref_set, main_set = build(reference), build(main)
    assert len(ref_set) == len(main_set) == 40
    assert all(s == "uts" for s in ref_set.supervisions)
    assert sum(s == "uts" for s in main_set.supervisions) == 8  # 20 % of the same scenes
    assert ref_set.dataset.rows == main_set.dataset.rows


def _table(gp2=(0.1, 0.05, 0.1), utss=(0.3, 0.05, 0.5), uts=(0.1, 0.05, 0.1)):
    """``{run: row}`` from (scale-only delta1, scale_shift delta1, shift cost) per run."""

    def row(values):
        delta, affine, shift = values
        return dict(scale_delta1_err=delta, scale_shift_delta1_err=affine, shift_cost=shift,
                    scale_right_angle_err_deg=1.0, seconds=1.0)  # fmt: skip

    return {"gp2": row(gp2), "utss_only": row(utss), "uts_only": row(uts)}


DEMO = DemoConfig(
    reference="uts_only",
    max_scale_delta1_err=0.08,
    max_scale_shift_delta1_err=0.05,
    max_shift_cost_ratio_to_reference=1.25,
    min_shift_cost_ratio=4.0,
)


def _verdicts(table) -> list[str]:
    return [line.split(":")[0] for line in target_checks(table, DEMO)]


def test_each_target_passes_on_its_threshold_and_fails_just_beyond_it():
    # On every threshold: 0.08, 0.05, gp2 = 1.25 x the reference, utss_only = 4 x gp2.
    edge = _table(gp2=(0.08, 0.05, 0.125), utss=(0.3, 0.05, 0.5), uts=(0.1, 0.05, 0.1))
    assert _verdicts(edge) == ["PASS", "PASS", "PASS", "PASS", "SKIP"]
    assert "1.25 x uts_only's 0.10000 = 0.12500" in target_checks(edge, DEMO)[2]
    beyond = _table(gp2=(0.0801, 0.0501, 0.1251), utss=(0.3, 0.05, 0.5), uts=(0.1, 0.05, 0.1))
    assert _verdicts(beyond) == ["FAIL", "FAIL", "FAIL", "FAIL", "SKIP"]
    # The reference is never compared as a baseline of the main run.
    assert not any("uts_only shift cost is" in line for line in target_checks(edge, DEMO))


def test_a_main_run_with_no_shift_cost_does_not_divide_by_zero():
    lines = target_checks(_table(gp2=(0.1, 0.05, 0.0), uts=(0.1, 0.05, 0.0)), DEMO)
    assert lines[2].startswith("PASS") and lines[3].startswith("PASS") and "infx" in lines[3]


STDS = {"gp2": {"scale_delta1_err": 0.03, "scale_shift_delta1_err": 0.003},
        "utss_only": {"scale_delta1_err": 0.04, "scale_shift_delta1_err": 0.004}}  # fmt: skip


@pytest.mark.parametrize(
    ("gap", "affine_gap", "verdicts"),
    [(0.1001, 0.0099, ["PASS", "PASS"]), (0.0999, 0.0101, ["FAIL", "FAIL"])],
)
def test_the_seed_spread_checks_use_two_standard_deviations_of_a_difference(
    gap, affine_gap, verdicts
):
    # std 0.03 and 0.04 per run: a difference of two single runs has std 0.05, twice it 0.1;
    # for the structure, std 0.003 and 0.004: twice the difference's std is 0.01.
    table = _table(gp2=(0.1, 0.05, 0.1), utss=(0.1 + gap, 0.05 + affine_gap, 0.5))
    lines = seed_spread_checks(table, "gp2", "utss_only", STDS)
    assert [line.split(":")[0] for line in lines] == verdicts
    assert "(0.1000" in lines[0] and "(0.0100" in lines[1]
    assert seed_spread_checks(table, "gp2", "utss_only", {})[0].startswith("SKIP")
