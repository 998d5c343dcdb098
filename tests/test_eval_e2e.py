"""scripts/eval.py end to end on fixtures of every evaluation dataset, as distributed: one run of
the command line as a user types it, the rest through the library it is a thin layer over."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from fixtures.eval_datasets import WRITERS, write_fixture

from gp2.data import build_dataset
from gp2.errors import BadSamplesError
from gp2.evaluation import (
    DEPTH_METRICS,
    EvalRun,
    PredictionSource,
    evaluate_model,
    run_evaluation,
)
from gp2.evaluation.pointcloud import read_ply
from gp2.evaluation.protocols import GroundTruth, get_protocol
from gp2.evaluation.report import read_summary, results_table
from gp2.models import build_model, load_model, save_model
from gp2.models.io import load_eval_model

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"
DATASETS = sorted(WRITERS) + ["synthetic"]  # synthetic: procedural, no root
SYNTHETIC = {"num": 2, "size": (64, 96)}


def run_script(name: str, *args: str) -> subprocess.CompletedProcess:
    """``python scripts/<name>.py ARGS`` as a user types it (PYTHONPATH inherited)."""
    command = [sys.executable, str(SCRIPTS / f"{name}.py"), *map(str, args)]
    return subprocess.run(command, capture_output=True, text=True, timeout=600)


def evaluate(out, datasets, roots=None, *, checkpoint=None, predictions=None, space=None,
             short_side=384, **options):  # fmt: skip
    """What ``scripts/eval.py`` does for these flags, through the library: the summary."""
    model = None if checkpoint is None else load_eval_model(checkpoint)
    source = PredictionSource(model, predictions, space, short_side)
    options.setdefault("allow_partial", True)
    run = EvalRun(tuple(datasets), Path(out), roots or {}, progress=False, **options)
    return run_evaluation(run, source)


def _synthetic_truth():
    dataset = build_dataset("synthetic", root=None, split="test", **SYNTHETIC)
    samples = [dataset[i] for i in range(len(dataset))]
    return {
        "ids": [s["id"] for s in samples],
        "depth_m": {s["id"]: s["target"][0].numpy() for s in samples},
        "mask": {s["id"]: s["mask"][0].numpy() for s in samples},
    }


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """Fixtures of every dataset, a tiny_lrn checkpoint and one run of scripts/eval.py on all."""
    base = tmp_path_factory.mktemp("e2e")
    truths = {name: write_fixture(name, base / name, num=2) for name in WRITERS}
    torch.manual_seed(0)
    checkpoint = save_model(base / "tiny.pt", build_model("tiny_lrn"))
    roots = {name: str(t["root"]) for name, t in truths.items()}
    truths["synthetic"] = _synthetic_truth()
    out = base / "ckpt_out"
    flags = [arg for name, root in roots.items() for arg in ("--root", f"{name}={root}")]
    argv = ["eval", "--datasets", *DATASETS, *flags, "--allow-partial", "--no-progress",
            "--synthetic-num", "2", "--synthetic-size", "64x96"]  # fmt: skip
    done = run_script(*argv, "--checkpoint", checkpoint, "--short-side", "64", "--out", out,
                      "--save-predictions", base / "pred")  # fmt: skip
    assert done.returncode == 0, done.stderr
    synthetic = {"dataset_options": {"synthetic": SYNTHETIC}}
    return {"base": base, "truths": truths, "roots": roots, "out": out, "argv": argv,
            "checkpoint": checkpoint, "synthetic": synthetic}  # fmt: skip


def _csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def _datasets(out):
    return json.loads((Path(out) / "summary.json").read_text())["datasets"]


def scale_aligned_metrics(log_depth, depth_m, mask, protocol) -> tuple[int, float, float]:
    """Valid pixels, delta1 error and rel of a log-depth map against the GT, written from
    docs/design.md §6 with numpy alone: the protocol's crop and depth range, exp(l + t) with t
    the lower median of log d* - l, then the share of max(d/d*, d*/d) >= 1.25 and |d - d*| / d*."""
    crop = protocol.border_crop
    if crop and log_depth.shape != depth_m.shape:
        depth_m, mask = depth_m[crop:-crop, crop:-crop], mask[crop:-crop, crop:-crop]
    valid = mask & (depth_m > protocol.min_depth) & (depth_m < protocol.depth_cap)
    log_pred, truth = log_depth[valid].astype(np.float64), depth_m[valid].astype(np.float64)
    residual = np.sort(np.log(truth) - log_pred)
    aligned = np.exp(log_pred + residual[(residual.size - 1) // 2])
    delta1 = np.mean(np.maximum(aligned / truth, truth / aligned) >= 1.25)
    return int(valid.sum()), float(delta1), float(np.mean(np.abs(aligned - truth) / truth))


def test_checkpoint_run_scores_each_sample_as_the_protocol_says_and_averages_the_rows(world):
    summary = _datasets(world["out"])
    assert sorted(summary) == sorted(DATASETS)
    for name, result in summary.items():
        rows = _csv(world["out"] / f"{name}.csv")
        assert result["num_samples"] == 2, name
        assert [r["id"] for r in rows] == world["truths"][name]["ids"], name
        for alignment in ("scale", "scale_shift"):
            for metric in DEPTH_METRICS:
                column = [float(r[f"{alignment}_{metric}"]) for r in rows]
                assert result[alignment][metric] == pytest.approx(np.mean(column), rel=1e-9)
        protocol = get_protocol(name)
        if protocol.ground_truth is GroundTruth.ORDINAL:
            continue
        truth = world["truths"][name]
        for row in rows:  # what was scored, as --save-predictions wrote it
            log_depth = np.load(world["base"] / "pred" / name / f"{row['id']}.npz")["prediction"]
            valid, delta1, rel = scale_aligned_metrics(
                log_depth, truth["depth_m"][row["id"]], truth["mask"][row["id"]], protocol
            )
            assert int(row["num_valid"]) == valid, name
            assert float(row["scale_delta1_err"]) == pytest.approx(delta1, abs=1e-6), name
            assert float(row["scale_rel"]) == pytest.approx(rel, rel=1e-5), name
        # fixtures hold 2 samples, not the whole split; synthetic is generated in full
        assert ("partial" in result) == (name != "synthetic"), name
    for name in ("stanford2d3ds", "synthetic"):
        assert "scale_point_rmse" in _csv(world["out"] / f"{name}.csv")[0]
    table = (world["out"] / "table.md").read_text()
    assert table.splitlines()[0].startswith("| method | tum δ>1.25 | nyu δ>1.25 | sintel rel")


def test_predictions_mode_reproduces_checkpoint_mode(world, tmp_path):
    # As a user types it, like the checkpoint run: the same process setup (threads), so that
    # the reductions run in the same order and the numbers agree to the last bit.
    done = run_script(*world["argv"], "--predictions", world["base"] / "pred", "--space",
                      "log_depth", "--out", tmp_path)  # fmt: skip
    assert done.returncode == 0, done.stderr
    # A saved .npz holds the log depth and the network's disparity (resized in disparity, the
    # official pred.exp() path) at the GT size, so every column replays exactly.
    for name in DATASETS:
        assert _csv(tmp_path / f"{name}.csv") == _csv(world["out"] / f"{name}.csv"), name
    assert _datasets(tmp_path) == _datasets(world["out"])


def test_scaled_ground_truth_at_dataset_resolution_scores_zero(world, tmp_path):
    # The GT itself x 3.5, saved as depth at the resolution the adapter serves (uncropped for
    # NYU): scores 0 under UTS everywhere, so framing, crop and masks line up per dataset.
    for name, truth in world["truths"].items():
        (tmp_path / "pred" / name).mkdir(parents=True)
        for sample_id in truth["ids"]:
            depth = np.where(truth["mask"][sample_id], truth["depth_m"][sample_id], 1.0)
            np.save(tmp_path / "pred" / name / f"{sample_id}.npy", 3.5 * depth.astype(np.float32))
    summary = evaluate(tmp_path / "out", DATASETS, world["roots"], predictions=tmp_path / "pred",
                       space="depth", **world["synthetic"])["datasets"]  # fmt: skip
    for name, result in summary.items():
        assert result["scale"]["rel"] == pytest.approx(0, abs=1e-5), name
        assert result["scale"]["delta1_err"] == 0, name
    for name in ("stanford2d3ds", "synthetic"):
        assert summary[name]["scale"]["point_rmse"] == pytest.approx(0, abs=1e-4), name


def test_missing_prediction_file_names_the_sample(world, tmp_path):
    name = "sintel"
    pred = tmp_path / "pred" / name
    pred.mkdir(parents=True)
    first, second = world["truths"][name]["ids"][:2]
    np.save(pred / f"{first}.npy", np.zeros((48, 64), np.float32))
    # the whole split is scanned first, then every sample without a prediction is named
    with pytest.raises(BadSamplesError, match=f"1 of 2 samples .*sample {name}/{second}"):
        evaluate(tmp_path / "out", [name], world["roots"], predictions=tmp_path / "pred",
                 space="log_depth")  # fmt: skip


def test_wrong_space_and_transposed_predictions_name_the_sample(world, tmp_path):
    name = "tum"
    ids = world["truths"][name]["ids"]
    (tmp_path / "pred" / name).mkdir(parents=True)
    for sample_id in ids:
        np.save(tmp_path / "pred" / name / f"{sample_id}.npy", -np.ones((48, 64), np.float32))
    files = {"predictions": tmp_path / "pred"}
    with pytest.raises(ValueError, match=f"sample {ids[0]}.*> 0"):
        evaluate(tmp_path / "a", [name], world["roots"], space="depth", **files)
    np.save(tmp_path / "pred" / name / f"{ids[0]}.npy", np.ones((640, 160), np.float32))
    with pytest.raises(ValueError, match=f"sample {ids[0]}.*aspect"):
        evaluate(tmp_path / "b", [name], world["roots"], space="log_depth", **files)


def test_partial_download_is_refused_with_counts(world, tmp_path):
    with pytest.raises(FileNotFoundError, match="found 2 of 100"):
        evaluate(tmp_path / "o", ["ibims1"], world["roots"], predictions=tmp_path, space="depth",
                 allow_partial=False)  # fmt: skip


def test_compare_ranks_methods_like_table_1(tmp_path):
    def summary(tum, nyu, sintel):
        cells = {"tum": ("delta1_err", tum), "nyu": ("delta1_err", nyu), "sintel": ("rel", sintel)}
        return {
            name: {
                "scale": {metric: value},
                "scale_shift": {metric: 1.0},
                "default_alignment": "scale",
            }
            for name, (metric, value) in cells.items()
        }

    for name, values in {
        "a": (0.10, 0.20, 0.30),
        "b": (0.20, 0.10, 0.40),
        "c": (0.30, 0.30, 0.20),
    }.items():
        (tmp_path / name).mkdir()
        # a and b as eval.py writes them now; c in the earlier flat layout, read the same
        content = summary(*values) if name == "c" else {"datasets": summary(*values)}
        (tmp_path / name / "summary.json").write_text(json.dumps(content))
    args = [f"{n}={tmp_path / n}" for n in "abc"]
    done = run_script("compare", *args, "--out", tmp_path / "t.md")
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0] == "| method | tum δ>1.25 | nyu δ>1.25 | sintel rel | rank |"
    # ranks a: 1,2,2 -> 1.67; b: 2,1,3 -> 2.00; c: 3,3,1 -> 2.33
    assert lines[2] == "| a | 0.100 | 0.200 | 0.300 | 1.67 |"
    assert lines[3].endswith("| 2.00 |") and lines[4].endswith("| 2.33 |")
    assert (tmp_path / "t.md").read_text().splitlines() == lines
    by_scale_shift = results_table({n: read_summary(tmp_path / n) for n in "abc"}, "scale_shift")
    assert all(line.endswith("| 2.00 |") for line in by_scale_shift.splitlines()[2:])


@pytest.mark.parametrize("name", ["stanford2d3ds", "eth3d"])  # eth3d: a 4x larger image
def test_visualize_writes_panels_and_point_clouds_where_there_are_intrinsics(world, tmp_path, name):
    truth = world["truths"][name]
    done = run_script(
        "visualize", "--dataset", name, "--root", truth["root"], "--num", "1", "--out", tmp_path,
        "--predictions", world["base"] / "pred", "--space", "log_depth",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    sample_id = truth["ids"][0]
    panels = cv2.imread(str(tmp_path / name / f"{sample_id}.png"))
    depth, mask = truth["depth_m"][sample_id], truth["mask"][sample_id]
    assert panels.shape == (depth.shape[0], 4 * depth.shape[1] + 3 * 4, 3)  # drawn on the GT grid
    k = truth["intrinsics"][sample_id]
    clouds = sorted(p.name for p in (tmp_path / name).glob("*.ply"))
    if k is None:  # the fixture's ETH3D samples carry no camera: no cloud can be unprojected
        assert name == "eth3d" and clouds == []
        return
    assert clouds == [f"{sample_id}_gt.ply", f"{sample_id}_pred.ply"]
    gt, colors = read_ply(tmp_path / name / f"{sample_id}_gt.ply")
    pred, _ = read_ply(tmp_path / name / f"{sample_id}_pred.ply")
    rows, cols = np.nonzero(mask)  # row-major, as the cloud is written
    z = depth[rows, cols]
    expected = np.stack([(cols - k[0, 2]) * z / k[0, 0], (rows - k[1, 2]) * z / k[1, 1], z], 1)
    assert len(colors) == len(gt) == len(pred) == len(z)
    np.testing.assert_allclose(gt, expected, rtol=1e-5, atol=1e-6)
    # the prediction's points lie on the same camera rays, at the predicted depths
    np.testing.assert_allclose(pred[:, :2] / pred[:, 2:], gt[:, :2] / gt[:, 2:], atol=1e-5)
    assert (tmp_path / name / f"{sample_id}_points.png").is_file()


def test_evaluate_model_api_matches_the_cli_and_restores_train_mode(world):
    model = load_model(world["checkpoint"]).train()
    dataset = build_dataset("synthetic", root=None, split="test", **SYNTHETIC)
    result = evaluate_model(model, dataset, progress=False, short_side=64, return_rows=True)
    assert model.training
    cli = _datasets(world["out"])["synthetic"]
    assert result["num_samples"] == cli["num_samples"] == 2
    for alignment in ("scale", "scale_shift"):
        assert result[alignment] == pytest.approx(cli[alignment], rel=1e-6)
    assert [r["id"] for r in result["rows"]] == world["truths"]["synthetic"]["ids"]
    assert (
        evaluate_model(model, dataset, max_samples=1, progress=False, short_side=64)["num_samples"]
        == 1
    )


def test_model_and_weights_mode_scores_like_the_checkpoint(world, tmp_path):
    state = torch.load(world["checkpoint"], weights_only=True)["model"]
    torch.save(state, tmp_path / "bare_state.pt")
    models = {
        "weights": load_eval_model(model_name="tiny_lrn", weights=tmp_path / "bare_state.pt"),
        "checkpoint": load_eval_model(world["checkpoint"]),
    }
    for mode, model in models.items():
        run = EvalRun(("synthetic",), tmp_path / mode, progress=False, **world["synthetic"])
        run_evaluation(run, PredictionSource(model, short_side=64))
    assert _csv(tmp_path / "weights" / "synthetic.csv") == _csv(
        tmp_path / "checkpoint" / "synthetic.csv"
    )
    with pytest.raises(ValueError, match="do not fit model 'small_lrn'"):
        load_eval_model(model_name="small_lrn", weights=tmp_path / "bare_state.pt")
