"""scripts/predict.py on a folder of 5 images, as a user runs it: every output written and read
back; the fast path through the library gives the same maps."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from gp2.data.io import read_image_rgb, read_png_uint16, write_image_rgb
from gp2.evaluation.pointcloud import read_ply
from gp2.models import build_model, predict, save_model
from gp2.models.inference import frozen_build_seconds, optimize_for_inference
from gp2.models.io import load_model
from gp2.models.lrn import LRNDecoder
from gp2.predict import (
    INDEX_NAME,
    PredictionIndex,
    PredictSettings,
    find_inputs,
    plan_outputs,
    predict_files,
)

REPO = Path(__file__).resolve().parents[1]
SIZES = [(40, 56), (40, 56), (40, 56), (48, 36), (40, 56)]  # a portrait one breaks the batch


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("predict")
    torch.manual_seed(0)
    checkpoint = save_model(root / "tiny.pt", build_model("tiny_lrn").eval())
    names = []
    for k, (h, w) in enumerate(SIZES):
        name = f"sub/img_{k}.png" if k == 4 else f"img_{k}.png"  # one in a subfolder: recursive
        rng = np.random.default_rng(k)
        write_image_rgb(root / "images" / name, rng.integers(0, 255, (h, w, 3), dtype=np.uint8))
        names.append(name)
    return root, checkpoint, names


@pytest.fixture(scope="module")
def runs(world, commands):
    """The two command lines, as typed (the session's command runner)."""
    root, checkpoint, _ = world
    common = ["scripts/predict.py", "--checkpoint", str(checkpoint), "--no-progress"]
    common += ["--device", "cpu"]
    folder = ["--input", "images", "--out", "folder", "--fov", "60", "--batch-size", "2"]
    pattern = ["--input", "images/img_*.png", "--out", "glob", "--space", "log_disparity"]
    done = [
        commands.run(argv, cwd=root)
        for argv in ([*common, *folder], [*common, *pattern, "--focal", "50"])
    ]
    for result in done:
        assert result.returncode == 0, result.stderr[-2000:]
    return done


def test_folder_writes_every_output_and_they_read_back(world, runs):
    root, checkpoint, names = world
    out = root / "folder"
    assert "network short side 384 px (the default" in runs[0].stdout  # the file does not say
    index = json.loads((out / INDEX_NAME).read_text())
    assert sorted(index["images"]) == sorted(names)
    model = load_model(checkpoint).eval()
    for name, (h, w) in zip(names, SIZES):
        entry = index["images"][name]
        assert entry["space"] == "depth" and entry["focal_source"] == "fov"
        depth = np.load(out / f"{name}.npy")
        assert depth.shape == (h, w) and depth.dtype == np.float32 and (depth > 0).all()
        expected = predict(model, read_image_rgb(root / "images" / name))["depth"].numpy()
        np.testing.assert_allclose(depth, expected, rtol=1e-4)  # batching changes nothing
        # The 16-bit PNG is the same map, linear over the range index.json gives.
        low, high = entry["png_min"], entry["png_max"]
        png = read_png_uint16(out / f"{name}.png").astype(np.float64) / 65535 * (high - low) + low
        assert np.abs(png - depth).max() <= (high - low) / 65535
        vis = cv2.imread(str(out / f"{name}_vis.png"))
        assert vis.shape[0] == 256 and vis.shape[1] > 2 * round(w * 256 / h)  # image | depth | bar
        points, colors = read_ply(out / f"{name}.ply")
        assert points.shape == (h * w, 3) and colors.shape == (h * w, 3)
        # z is the depth; the horizontal FoV is 60 degrees: x / z spans tan(30°) at the borders.
        np.testing.assert_allclose(np.sort(points[:, 2]), np.sort(depth.ravel()), rtol=1e-5)
        x_over_z = points[:, 0] / points[:, 2]
        half_width = (w - 1) / 2 / ((w / 2) / math.tan(math.radians(30)))
        assert x_over_z.max() == pytest.approx(half_width, rel=1e-4)
        assert entry["focal_px"] == pytest.approx((w / 2) / math.tan(math.radians(30)), rel=1e-6)


def test_space_glob_and_focal(world, runs):
    root, _, names = world
    out = root / "glob"
    index = json.loads((out / INDEX_NAME).read_text())
    assert sorted(index["images"]) == [n for n in names if "/" not in n]  # not recursive
    entry = index["images"]["img_0.png"]
    assert entry["space"] == "log_disparity" and "additive constant" in entry["meaning"]
    assert entry["focal_px"] == pytest.approx(50.0) and entry["focal_source"] == "focal"
    log_disparity = np.load(out / "img_0.png.npy")
    points, _ = read_ply(out / "img_0.png.ply")
    np.testing.assert_allclose(np.sort(points[:, 2]), np.sort(np.exp(-log_disparity).ravel()),
                               rtol=1e-5)  # fmt: skip


def test_the_fast_path_gives_the_same_depth_and_builds_a_graph_per_size(world, monkeypatch):
    root, checkpoint, names = world
    # As LeReSDecoder does: ask the fast path for a frozen graph (one per network input size).
    monkeypatch.setattr(LRNDecoder, "fast_graph", "frozen", raising=False)
    model = load_model(checkpoint)
    settings = PredictSettings(batch_size=2)
    maps = {}
    for label, net in (("eager", model), ("fast", optimize_for_inference(model))):
        out = root / f"lib_{label}"
        planned = plan_outputs(find_inputs(str(root / "images")), out, settings.kinds)
        index = PredictionIndex(out)
        index.start_run({"label": label})
        predict_files(net, planned, index, settings, progress=False)
        maps[label] = {name: np.load(out / f"{name}.npy") for name in names}
        if label == "fast":
            # 40x56 -> 384x544 (batches of 2, then 1), 48x36 -> 512x384.
            assert {"2x3x384x544", "1x3x512x384"} <= set(frozen_build_seconds(net))
    for name in names:
        np.testing.assert_allclose(maps["fast"][name], maps["eager"][name], rtol=1e-6)
