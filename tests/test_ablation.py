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
from gp2.errors import TrainingError
from gp2.evaluation.planarity import planarity_error, plane_fits
from gp2.evaluation.plot import line_plot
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


def _cell(delta, std=0.0, shift=None, n=3):
    metrics = {"delta1_err": {"mean": delta, "std": std, "n": n}}
    if shift is not None:
        metrics["shift_cost"] = {"mean": shift, "std": 0.0, "n": n}
    return {"metrics": {"all": metrics}}


def test_claim_checks_use_the_issue_thresholds_on_seed_means():
    results = {
        "gp2_r0.2": _cell(0.10, 0.01, shift=0.1),
        "uts_only_r0.2": _cell(0.20, 0.01),
        "uts_only_r1": _cell(0.081, 0.01),
        "gp2_r1": _cell(0.08),
        "utss_only": _cell(0.49, shift=0.49),
    }
    checks = ablation.claim_checks(results, (0.2, 1.0))
    assert [c["passed"] for c in checks] == [True, False, True, True]  # 0.49 < 5 x 0.10 fails
    assert "delta1 ratio 4.90x" in checks[1]["detail"] and checks[1]["split"] == "all"


def test_a_difference_inside_two_standard_errors_is_not_a_win():
    # Means 0.10 vs 0.12, std 0.02 over 3 seeds: SE of the difference 0.0163, 2 SE = 0.0327.
    results = {
        "gp2_r0.2": _cell(0.10, 0.02, shift=0.1),
        "uts_only_r0.2": _cell(0.12, 0.02),
        "uts_only_r1": _cell(0.11, 0.02),
        "utss_only": _cell(0.5, shift=0.6),
    }

    def passed(claim: str) -> bool:
        checks = ablation.claim_checks(results, (0.2, 1.0))
        return next(c["passed"] for c in checks if c["claim"].startswith(claim))

    assert passed("GP² beats") is False and passed("regime") is False
    results["uts_only_r0.2"] = _cell(0.134, 0.02)  # 0.034 > 2 SE now
    assert passed("GP² beats") is True
    assert passed("regime") is False  # 0.134 -> 0.11: 0.024 is inside 2 SE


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
        delta = run["metrics"]["all"]["delta1_err"]
        assert delta["n"] == 2 and math.isfinite(delta["mean"]) and len(delta["values"]) == 2
    # Different seeds train different models: their scores differ.
    assert len(set(report["cells"]["gp2_r1"]["metrics"]["all"]["delta1_err"]["values"])) == 2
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
    assert nyu["delta1_err"]["n"] == 1 and math.isfinite(nyu["delta1_err"]["mean"])
    assert nyu["planarity"]["mean"] is None  # NYU has no plane ids


def test_planarity_hook_scores_the_scale_aligned_prediction_on_true_planes():
    depth, k, plane_id, valid, normals = _scene()
    sample = {"intrinsics": k, "plane_id": plane_id[None], "normals": normals}
    # duck-typed ScoredSample: what the evaluator hands a row hook
    scored = SimpleNamespace(
        sample=sample,
        valid=valid[None, None],
        aligned={Alignment.SCALE: 2.5 * depth[None, None], Alignment.SCALE_SHIFT: None},
    )
    row = ablation.planarity_hook(scored)
    assert set(row) == {"scale_planarity", "scale_normal_err_deg"}
    assert row["scale_planarity"] < 1e-4 and row["scale_normal_err_deg"] < 0.1
    bent = torch.where(valid, 1.0 / (1.0 / depth.clamp(min=1e-6) + 0.3), 0.0)
    scored.aligned[Alignment.SCALE] = bent[None, None]
    assert ablation.planarity_hook(scored)["scale_normal_err_deg"] > 5.0
    del sample["plane_id"]  # e.g. NYU: nothing to score, but the same columns
    assert ablation.planarity_hook(scored) == {
        "scale_planarity": None,
        "scale_normal_err_deg": None,
    }
