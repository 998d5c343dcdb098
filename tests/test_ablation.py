import json
import math
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import torch
from fixtures.eval_datasets import write_fixture
from fixtures.train_datasets import write_nyu_raw

from gp2.data.synthetic import render_scene
from gp2.engine.runlock import RunLock
from gp2.errors import ConfigError, TrainingError
from gp2.evaluation.planarity import planarity_error, plane_fits
from gp2.evaluation.plot import line_plot
from gp2.evaluation.scoring import planarity_row
from gp2.experiments import ablation, ablation_cli
from gp2.structures import Alignment

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def _scene():
    scene = render_scene(3, 64, 96, "indoor")
    return (
        torch.from_numpy(np.where(scene["mask"], scene["depth"], 0.0).astype(np.float32)),
        torch.from_numpy(scene["intrinsics"].astype(np.float32)),
        torch.from_numpy(scene["plane_id"].astype(np.int64)),
        torch.from_numpy(scene["mask"]),
        torch.from_numpy(scene["normals"].transpose(2, 0, 1).copy()),
    )


def test_true_depth_is_planar_with_true_normals_at_any_scale():
    depth, k, plane_id, valid, normals = _scene()
    assert len(plane_fits(depth, k, plane_id, valid, normals)) >= 3, "the scene should have planes"
    for scale in (1.0, 3.7):
        errors = planarity_error(scale * depth, k, plane_id, valid, normals)
        assert errors["planarity"] < 1e-4 and errors["normal_err_deg"] < 0.1


def test_a_disparity_shift_keeps_planes_planar_but_turns_them():
    depth, k, plane_id, valid, normals = _scene()
    disparity = torch.where(valid, 1.0 / depth.clamp(min=1e-6), 0.0)
    bent = torch.where(valid, 1.0 / (disparity + 0.5 * disparity[valid].median()), 0.0)
    errors = planarity_error(bent, k, plane_id, valid, normals)
    assert errors["planarity"] < 1e-4  # projective maps keep planes planes
    assert errors["normal_err_deg"] > 5.0
    noisy = depth * (
        1 + 0.05 * torch.randn(depth.shape, generator=torch.Generator().manual_seed(0))
    )
    assert planarity_error(noisy, k, plane_id, valid)["planarity"] > 1e-3


def test_plan_runs_covers_every_method_and_the_domain_shift():
    budget = ablation.QUICK
    runs = ablation.plan_runs(budget, {"name": "synthetic"}, {"name": "synthetic", "root": "x"})
    names = [r.name for r in runs]
    for r in budget.ratios:
        assert f"gp2_r{r:g}" in names and f"uts_only_r{r:g}" in names
    assert {"utss_only", "shift_gp2", "shift_uts_only"} <= set(names)
    uts_only = next(r for r in runs if r.name == f"uts_only_r{budget.ratios[0]:g}")
    assert uts_only.datasets[0]["options"] == {"uts_ratio": budget.ratios[0], "part": "uts"}
    assert len(next(r for r in runs if r.name == "shift_gp2").datasets) == 2


def _cell(**metrics):
    """A cell of seeds 0, 1, 2 on test set ``all``: ``metric=[value per seed]``."""
    stats = {name: {**ablation.seed_stats(values), "values": values}
             for name, values in metrics.items()}  # fmt: skip
    return {"seeds": [0, 1, 2], "metrics": {"all": stats}}


def _claims(results, ratios=(0.2, 1.0)):
    return {c["claim"].split(" (")[0]: c for c in ablation.claim_checks(results, ratios)}


BASE = {
    "gp2_r0.2": _cell(scale_delta1_err=[0.10, 0.11, 0.12],
                      scale_shift_delta1_err=[0.06, 0.07, 0.065],
                      shift_cost=[0.02, 0.03, 0.025], power_delta1_err=[0.06, 0.07, 0.08],
                      log_slope=[0.95, 0.9, 1.0]),
    "uts_only_r0.2": _cell(scale_delta1_err=[0.13, 0.15, 0.14]),
    "uts_only_r1": _cell(scale_delta1_err=[0.09, 0.096, 0.097], shift_cost=[0.02, 0.02, 0.02]),
    "utss_only": _cell(scale_delta1_err=[0.40, 0.38, 0.39],
                       scale_shift_delta1_err=[0.065, 0.06, 0.07],
                       shift_cost=[0.1, 0.1, 0.1], power_delta1_err=[0.06, 0.05, 0.07],
                       log_slope=[1.5, 1.4, 1.45]),
}  # fmt: skip


def _values(name):
    return {k: v["values"] for k, v in BASE[name]["metrics"]["all"].items()}


def test_every_claim_carries_its_paired_t_test_over_seeds():
    claims = _claims(BASE)
    gp2_vs_uts = claims["GP² beats UTS-only at every UTS ratio below 1.0"]
    (test,) = gp2_vs_uts["tests"]
    # differences -0.03, -0.04, -0.02: mean -0.03, sd 0.01, t = -0.03 / (0.01 / sqrt 3)
    assert test["n"] == 3 and test["df"] == 2
    assert test["mean"] == pytest.approx(-0.03) and test["t"] == pytest.approx(-5.196, abs=1e-3)
    assert test["p"] == pytest.approx(0.0351, abs=1e-4)  # scipy.stats.ttest_rel's
    assert gp2_vs_uts["passed"] and "t(2) = -5.20, p = 0.035" in gp2_vs_uts["detail"]
    assert all(c["split"] == "all" and c["tests"] for c in claims.values())


def test_each_claim_passes_and_fails_on_its_threshold():
    claims = _claims(BASE)
    assert claims["GP² at 20 % UTS within 1.25x of UTS-only on 100 % UTS"]["passed"]
    assert claims["GP² at 20 % UTS beats UTSS-only"]["passed"]
    assert claims["GP² at 20 % UTS and UTSS-only learn the same structure"]["passed"]
    assert claims["UTSS-only has at least 4x the shift cost of GP² at 20 % UTS"]["passed"]
    reference = "GP²'s shift cost at 20 % UTS within 1.25x of UTS-only's on 100 % UTS"
    assert not claims[reference]["passed"]  # 0.025 > 1.25 x 0.02
    assert claims["regime: UTS-only improves with more UTS data"]["passed"]
    worse = dict(BASE, utss_only=_cell(**{**_values("utss_only"), "shift_cost": [0.09, 0.1, 0.1]}))
    # 4 x 0.025 = 0.1 > the mean 0.0967: the 4x claim fails just under its threshold.
    assert not _claims(worse)["UTSS-only has at least 4x the shift cost of GP² at 20 % UTS"][
        "passed"
    ]


def test_a_consistent_but_small_difference_is_not_a_win_with_three_seeds():
    # GP² lower on every seed, but by 0.02, 0.001, 0.03: t = -2.0, p = 0.18 (df 2).
    results = dict(BASE, **{"uts_only_r0.2": _cell(scale_delta1_err=[0.12, 0.111, 0.15])})
    claim = _claims(results)["GP² beats UTS-only at every UTS ratio below 1.0"]
    assert not claim["passed"] and claim["tests"][0]["p"] > 0.05


def test_the_range_hypothesis_reads_the_power_law_aligned_error():
    claim = "range hypothesis: the best power law"
    assert not next(c for k, c in _claims(BASE).items() if k.startswith(claim))["passed"]
    undone = {k: v["values"] for k, v in BASE["gp2_r0.2"]["metrics"]["all"].items()}
    results = dict(
        BASE, **{"gp2_r0.2": _cell(**{**undone, "power_delta1_err": [0.05, 0.05, 0.07]})}
    )
    assert next(c for k, c in _claims(results).items() if k.startswith(claim))["passed"]


def test_a_claim_whose_runs_are_missing_is_left_out():
    results = {k: v for k, v in BASE.items() if k != "utss_only"}
    claims = _claims(results)
    assert not any("UTSS-only" in claim for claim in claims)
    assert "GP² beats UTS-only at every UTS ratio below 1.0" in claims


def test_seed_stats_are_mean_and_sample_std_of_the_finite_values():
    stats = ablation.seed_stats([1.0, 2.0, None, 3.0])
    assert stats["mean"] == 2.0 and stats["std"] == 1.0 and stats["n"] == 3
    assert ablation.seed_stats([None])["mean"] is None
    assert ablation.seed_stats([0.5])["std"] == 0.0


def test_ablation_end_to_end_on_a_tiny_budget(tmp_path):
    out = tmp_path / "ablation"
    argv = [
        "--out", str(out), "--ratios", "0.5", "1.0", "--steps", "2", "--num-train", "8",
        "--num-test", "2", "--size", "64", "64", "--model", "tiny_lrn", "--no-domain-shift",
        "--pictures", "1", "--seeds", "0,1", "train.batch_size=4",
    ]  # fmt: skip
    # A run that fails (here: its run directory is held by another live process) is reported at
    # the end, after the others finished; the re-run trains only that one.
    failure = pytest.raises(TrainingError, match=r"1 of 10 runs failed.*gp2_r1 seed 0")
    with RunLock(out / "gp2_r1" / "seed0"), failure:
        ablation_cli.main(argv)
    assert not (out / "results.json").exists()
    kept = (out / "gp2_r0.5" / "seed0" / "result.json").stat().st_mtime_ns
    assert ablation_cli.main(argv) == 0
    assert (out / "gp2_r0.5" / "seed0" / "result.json").stat().st_mtime_ns == kept
    report = json.loads((out / "results.json").read_text())
    assert set(report["cells"]) == {
        "gp2_r0.5",
        "uts_only_r0.5",
        "gp2_r1",
        "uts_only_r1",
        "utss_only",
    }
    for run in report["cells"].values():
        assert run["steps"] == 2 and run["seeds"] == [0, 1]
        delta = run["metrics"]["all"]["scale_delta1_err"]
        assert delta["n"] == 2 and math.isfinite(delta["mean"]) and len(delta["values"]) == 2
    # Different seeds train different models: their scores differ.
    assert len(set(report["cells"]["gp2_r1"]["metrics"]["all"]["scale_delta1_err"]["values"])) == 2
    figure = cv2.imread(str(out / "uts_ratio.png"))
    assert figure is not None and figure.shape[0] > 100
    assert (out / "pointclouds" / "scene0_pointclouds.png").is_file()
    assert (out / "pointclouds" / "scene0_ground_truth.ply").is_file()
    # A second invocation reuses every finished run instead of retraining.
    before = (out / "gp2_r0.5" / "seed1" / "result.json").stat().st_mtime_ns
    assert ablation_cli.main(argv) == 0
    assert (out / "gp2_r0.5" / "seed1" / "result.json").stat().st_mtime_ns == before


@pytest.mark.parametrize("log_x", [True, False])
def test_line_plot_writes_a_png(tmp_path, log_x):
    path = line_plot(
        tmp_path / "p.png", {"a": ([0.1, 1.0], [0.3, 0.1]), "b": ([0.1, 1.0], [None, 0.2])},
        title="t", xlabel="x", ylabel="y", log_x=log_x, hlines={"ref": 0.25},
    )  # fmt: skip
    image = cv2.imread(str(path))
    assert image is not None and (image < 250).any()


def test_ablation_runs_on_nyu_raw_with_the_nyu_test_split(tmp_path):
    write_nyu_raw(tmp_path / "nyu_raw", num=4)
    write_fixture("nyu", tmp_path / "nyu", num=2)
    out = tmp_path / "ablation"
    argv = [
        "--out", str(out), "--ratios", "0.5", "1.0", "--steps", "1", "--size", "64", "96",
        "--model", "tiny_lrn", "--pictures", "0", "--train-dataset", "nyu_raw",
        "--train-root", str(tmp_path / "nyu_raw"), "--test-dataset", "nyu",
        "--test-root", str(tmp_path / "nyu"), "--seeds", "0", "train.batch_size=2",
    ]  # fmt: skip
    assert ablation_cli.main(argv) == 0
    report = json.loads((out / "results.json").read_text())
    assert report["primary_test_set"] == "all"
    nyu = report["cells"]["gp2_r0.5"]["metrics"]["nyu"]
    assert nyu["scale_delta1_err"]["n"] == 1 and math.isfinite(nyu["scale_delta1_err"]["mean"])
    assert nyu["scale_planarity"]["mean"] is None  # NYU has no plane ids


def test_the_planarity_row_scores_the_scale_aligned_prediction_on_true_planes():
    depth, k, plane_id, valid, normals = _scene()
    sample = {"intrinsics": k, "plane_id": plane_id[None], "normals": normals}
    # duck-typed ScoredSample: what the evaluator hands a row hook
    scored = SimpleNamespace(
        sample=sample,
        valid=valid[None, None],
        aligned={Alignment.SCALE: 2.5 * depth[None, None], Alignment.SCALE_SHIFT: None},
    )
    row = planarity_row(scored)
    assert set(row) == {"scale_planarity", "scale_normal_err_deg"}
    assert row["scale_planarity"] < 1e-4 and row["scale_normal_err_deg"] < 0.1
    bent = torch.where(valid, 1.0 / (1.0 / depth.clamp(min=1e-6) + 0.3), 0.0)
    scored.aligned[Alignment.SCALE] = bent[None, None]
    assert planarity_row(scored)["scale_normal_err_deg"] > 5.0
    del sample["plane_id"]  # e.g. NYU: nothing to score, but the same columns
    assert planarity_row(scored) == {
        "scale_planarity": None,
        "scale_normal_err_deg": None,
    }


def test_the_power_law_row_reads_a_compressed_range_and_undoes_it():
    depth, _, _, valid, _ = _scene()
    gt = depth[None, None]
    mask = valid[None, None]
    for k in (1.0, 0.6):
        compressed = torch.where(mask, 3.0 * gt.clamp(min=1e-6) ** k, 0.0)
        scored = SimpleNamespace(valid=mask, depth_gt=gt, aligned={Alignment.SCALE: compressed})
        row = ablation.power_law_row(scored)
        assert row["log_slope"] == pytest.approx(k, abs=1e-4)
        assert row["power_delta1_err"] == 0.0
    noise = torch.exp(0.5 * torch.randn(gt.shape, generator=torch.Generator().manual_seed(0)))
    scored = SimpleNamespace(valid=mask, depth_gt=gt, aligned={Alignment.SCALE: gt * noise})
    row = ablation.power_law_row(scored)
    assert row["power_delta1_err"] > 0.0  # noise is not a range distortion
    flat = torch.where(mask, torch.ones_like(gt), 0.0)
    row = ablation.power_law_row(
        SimpleNamespace(valid=mask, depth_gt=flat, aligned={Alignment.SCALE: gt})
    )
    assert row == {"log_slope": None, "power_delta1_err": None}


def test_the_sealed_test_split_is_scored_whole_or_refused():
    data = ablation.synthetic_data(ablation.FULL, "test")
    indoor = data.test_specs["indoor"]
    assert indoor["split"] == "test" and indoor["options"]["seed"] == 2301
    assert data.test_specs["outdoor"]["options"]["seed"] == 2302
    assert ablation.synthetic_data(ablation.FULL, "val").test_specs["indoor"]["split"] == "val"
    with pytest.raises(ConfigError, match="rooms_indoor is 100 scenes.*--split val"):
        ablation.synthetic_data(ablation.QUICK, "test")
    args = ablation_cli.parse_args(["--steps", "2"])
    assert ablation_cli.budget_from_args(args) != ablation.FULL  # so it scores on val


def test_old_result_files_read_with_the_columns_names_and_one_warning(tmp_path):
    old = {"indoor": {"delta1_err": 0.1, "structure_delta1_err": 0.05, "right_angle_err_deg": 9.0,
                      "shift_cost": 0.02}}  # fmt: skip
    with pytest.warns(UserWarning, match="old ablation metric names") as caught:
        renamed = ablation.renamed_legacy_keys(old, tmp_path / "result.json")
    assert len(caught) == 1
    new = {"scale_delta1_err": 0.1, "scale_shift_delta1_err": 0.05,
           "scale_right_angle_err_deg": 9.0, "shift_cost": 0.02}  # fmt: skip
    assert renamed == {"indoor": new}
    # Every old name maps to a column the summaries report; a current file reads unchanged.
    assert set(ablation.LEGACY_SUMMARY_KEYS.values()) <= set(ablation.REPORTED)
    assert ablation.renamed_legacy_keys(renamed, tmp_path / "new.json") == renamed


def test_one_ratio_has_no_regime_check():
    claims = _claims(BASE, ratios=(0.2,))
    assert not [c for c in claims if c.startswith("regime")]
    assert [c for c in _claims(BASE) if c.startswith("regime")]


def test_a_rescored_ablation_keeps_its_first_scoring_time_and_records_the_last():
    data = ablation.Data(train={}, mixed=None, test_specs={}, synthetic=True, split="test")
    results = {
        "rescored": {"scored_utc": [["2026-12-19T22:41:26+00:00", "2026-12-20T02:35:00+00:00"],
                                    ["2026-12-19T22:50:00+00:00"]]},
        "written_before_rescoring": {"scored_utc": ["2026-12-19T22:45:00+00:00"]},
    }  # fmt: skip
    sealed = ablation.evaluation_record(data, results)["sealed"]
    assert sealed["first_scored_utc"] == "2026-12-19T22:41:26+00:00"
    assert sealed["last_scored_utc"] == "2026-12-20T02:35:00+00:00"
