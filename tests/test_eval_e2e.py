"""scripts/eval.py end to end on fixtures of every evaluation dataset, as distributed."""

import csv
import importlib.util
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
from gp2.evaluation import DEPTH_METRICS, evaluate_model
from gp2.evaluation.pointcloud import read_ply
from gp2.models import build_model, load_model, save_model

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"
DATASETS = sorted(WRITERS) + ["synthetic"]  # synthetic: procedural, no root
SYNTHETIC = {"num": 2, "size": (64, 96)}


def _script(name):
    spec = importlib.util.spec_from_file_location(f"_gp2_script_{name}", SCRIPTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


eval_script = _script("eval")


def _synthetic_truth():
    dataset = build_dataset("synthetic", root=None, split="test", **SYNTHETIC)
    samples = [dataset[i] for i in range(len(dataset))]
    return {
        "ids": [s["id"] for s in samples],
        "depth_m": {s["id"]: s["target"][0].numpy() for s in samples},
        "mask": {s["id"]: s["mask"][0].numpy() for s in samples},
    }


def _roots(truths):
    return [arg for name, t in truths.items() for arg in ("--root", f"{name}={t['root']}")]


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """Fixtures of every dataset, a tiny_lrn checkpoint and one checkpoint-mode run."""
    base = tmp_path_factory.mktemp("e2e")
    truths = {name: write_fixture(name, base / name, num=2) for name in WRITERS}
    torch.manual_seed(0)
    checkpoint = save_model(base / "tiny.pt", build_model("tiny_lrn"))
    common = ["--datasets", *DATASETS, *_roots(truths), "--allow-partial", "--short-side", "64"]
    common += ["--synthetic-num", "2", "--synthetic-size", "64x96"]
    truths["synthetic"] = _synthetic_truth()
    out = base / "ckpt_out"
    argv = [*common, "--checkpoint", str(checkpoint), "--out", str(out)]
    assert eval_script.main([*argv, "--save-predictions", str(base / "pred"), "--no-progress"]) == 0
    return {"base": base, "truths": truths, "common": common, "out": out}


def _csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_checkpoint_run_writes_summary_csv_and_table(world):
    summary = json.loads((world["out"] / "summary.json").read_text())
    assert sorted(summary) == sorted(DATASETS)
    for name, result in summary.items():
        assert result["num_samples"] == 2, name
        for alignment in ("scale", "scale_shift"):
            assert set(DEPTH_METRICS) <= set(result[alignment]), name
            assert 0 <= result[alignment]["delta1_err"] <= 1
            assert result[alignment]["rel"] > 0  # an untrained model is not perfect
        rows = _csv(world["out"] / f"{name}.csv")
        assert [r["id"] for r in rows] == world["truths"][name]["ids"]
        # fixtures hold 2 samples, not the whole split; synthetic is generated in full
        assert ("partial" in result) == (name != "synthetic"), name
    for name in ("stanford2d3ds", "synthetic"):
        assert "scale_point_rmse" in _csv(world["out"] / f"{name}.csv")[0]
    table = (world["out"] / "table.md").read_text()
    assert table.splitlines()[0].startswith("| method | tum δ>1.25 | nyu δ>1.25 | sintel rel")


def test_predictions_mode_reproduces_checkpoint_mode(world):
    out = world["base"] / "pred_out"
    argv = [*world["common"], "--predictions", str(world["base"] / "pred"), "--space", "log_depth"]
    assert eval_script.main([*argv, "--out", str(out), "--no-progress"]) == 0
    # A saved .npz holds the log depth and the network's disparity (resized in disparity, the
    # official pred.exp() path) at the GT size, so every column replays exactly.
    for name in DATASETS:
        assert _csv(out / f"{name}.csv") == _csv(world["out"] / f"{name}.csv"), name
    a = json.loads((out / "summary.json").read_text())
    b = json.loads((world["out"] / "summary.json").read_text())
    assert a == b


def test_scaled_ground_truth_at_dataset_resolution_scores_zero(world, tmp_path):
    # The GT itself x 3.5, saved as depth at the resolution the adapter serves (uncropped for
    # NYU): scores 0 under UTS everywhere, so framing, crop and masks line up per dataset.
    for name, truth in world["truths"].items():
        (tmp_path / "pred" / name).mkdir(parents=True)
        for sample_id in truth["ids"]:
            depth = np.where(truth["mask"][sample_id], truth["depth_m"][sample_id], 1.0)
            np.save(tmp_path / "pred" / name / f"{sample_id}.npy", 3.5 * depth.astype(np.float32))
    argv = [*world["common"], "--predictions", str(tmp_path / "pred"), "--space", "depth"]
    assert eval_script.main([*argv, "--out", str(tmp_path / "out"), "--no-progress"]) == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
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
    argv = ["--datasets", name, "--root", f"{name}={world['truths'][name]['root']}"]
    argv += ["--allow-partial", "--predictions", str(tmp_path / "pred"), "--space", "log_depth"]
    # the whole split is scanned first, then every sample without a prediction is named
    with pytest.raises(BadSamplesError, match=f"1 of 2 samples .*sample {name}/{second}"):
        eval_script.main([*argv, "--out", str(tmp_path / "out"), "--no-progress"])


def test_wrong_space_and_transposed_predictions_name_the_sample(world, tmp_path):
    name = "tum"
    ids = world["truths"][name]["ids"]
    argv = ["--datasets", name, "--root", f"{name}={world['truths'][name]['root']}"]
    argv += ["--allow-partial", "--predictions", str(tmp_path / "pred"), "--out", str(tmp_path)]
    (tmp_path / "pred" / name).mkdir(parents=True)
    for sample_id in ids:
        np.save(tmp_path / "pred" / name / f"{sample_id}.npy", -np.ones((48, 64), np.float32))
    with pytest.raises(ValueError, match=f"sample {ids[0]}.*> 0"):
        eval_script.main([*argv, "--space", "depth", "--no-progress"])
    np.save(tmp_path / "pred" / name / f"{ids[0]}.npy", np.ones((640, 160), np.float32))
    with pytest.raises(ValueError, match=f"sample {ids[0]}.*aspect"):
        eval_script.main([*argv, "--space", "log_depth", "--no-progress"])


def test_partial_download_is_refused_with_counts(world, tmp_path):
    name = "ibims1"
    argv = ["--datasets", name, "--root", f"{name}={world['truths'][name]['root']}"]
    argv += ["--predictions", str(tmp_path), "--space", "depth", "--out", str(tmp_path / "o")]
    with pytest.raises(FileNotFoundError, match="found 2 of 100"):
        eval_script.main([*argv, "--no-progress"])


def _run(name, argv):
    """``python scripts/<name>.py ARGV`` as a user runs it; its stdout."""
    command = [sys.executable, str(SCRIPTS / f"{name}.py"), *map(str, argv)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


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
        (tmp_path / name / "summary.json").write_text(json.dumps(summary(*values)))
    args = [f"{n}={tmp_path / n}" for n in "abc"]
    lines = _run("compare", [*args, "--out", tmp_path / "t.md"]).splitlines()
    assert lines[0] == "| method | tum δ>1.25 | nyu δ>1.25 | sintel rel | rank |"
    # ranks a: 1,2,2 -> 1.67; b: 2,1,3 -> 2.00; c: 3,3,1 -> 2.33
    assert lines[2] == "| a | 0.100 | 0.200 | 0.300 | 1.67 |"
    assert lines[3].endswith("| 2.00 |") and lines[4].endswith("| 2.33 |")
    assert (tmp_path / "t.md").read_text().splitlines() == lines
    shifted = _run("compare", [*args, "--alignment", "scale_shift"]).splitlines()
    assert all(line.endswith("| 2.00 |") for line in shifted[2:])


@pytest.mark.parametrize("name", ["stanford2d3ds", "eth3d"])  # eth3d: a 4x larger image
def test_visualize_writes_panels_and_point_clouds(world, tmp_path, name):
    truth = world["truths"][name]
    argv = ["--dataset", name, "--root", str(truth["root"]), "--num", "1", "--out", str(tmp_path)]
    argv += ["--predictions", str(world["base"] / "pred"), "--space", "log_depth"]
    _run("visualize", argv)
    sample_id = truth["ids"][0]
    panels = cv2.imread(str(tmp_path / name / f"{sample_id}.png"))
    height, width = truth["depth_m"][sample_id].shape
    assert panels.shape == (height, 4 * width + 3 * 4, 3)  # the image drawn on the GT's grid
    if truth["intrinsics"][sample_id] is None:
        return
    points, colors = read_ply(tmp_path / name / f"{sample_id}_gt.ply")
    assert len(points) == int(truth["mask"][sample_id].sum()) == len(colors)
    assert (tmp_path / name / f"{sample_id}_points.png").is_file()


def test_evaluate_model_api_matches_the_cli_and_restores_train_mode(world):
    model = load_model(world["base"] / "tiny.pt").train()
    dataset = build_dataset("synthetic", root=None, split="test", **SYNTHETIC)
    result = evaluate_model(model, dataset, progress=False, short_side=64, return_rows=True)
    assert model.training
    cli = json.loads((world["out"] / "summary.json").read_text())["synthetic"]
    assert result["num_samples"] == cli["num_samples"] == 2
    for alignment in ("scale", "scale_shift"):
        assert result[alignment] == pytest.approx(cli[alignment], rel=1e-6)
    assert [r["id"] for r in result["rows"]] == world["truths"]["synthetic"]["ids"]
    assert (
        evaluate_model(model, dataset, max_samples=1, progress=False, short_side=64)["num_samples"]
        == 1
    )


def test_model_and_weights_mode_scores_like_the_checkpoint(world, tmp_path):
    state = torch.load(world["base"] / "tiny.pt", weights_only=True)["model"]
    torch.save(state, tmp_path / "bare_state.pt")
    data = ["--datasets", "synthetic", "--synthetic-num", "2", "--synthetic-size", "64x96"]
    weights = ["--weights", str(tmp_path / "bare_state.pt"), "--out", str(tmp_path)]
    argv = [*data, *weights, "--model", "tiny_lrn"]
    assert eval_script.main([*argv, "--short-side", "64", "--no-progress"]) == 0
    assert _csv(tmp_path / "synthetic.csv") == _csv(world["out"] / "synthetic.csv")
    with pytest.raises(ValueError, match="do not fit model 'small_lrn'"):
        eval_script.main([*data, *weights, "--model", "small_lrn"])
