"""The evaluation of scripts/eval.py on fixtures in the official GP² release's layouts: ETH3D's
full image given to the network and its scores at the 1/4 GT resolution, Sintel's two folders,
DIW's WHDR in summary.json and table.md."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from gp2.data import build_dataset
from gp2.evaluation import evaluate_model
from tests.fixtures.eval_datasets import DIW_SIZES, write_diw, write_fixture
from tests.test_eval_e2e import evaluate


def _eval(tmp_path: Path, dataset: str, root: Path, space: str) -> dict:
    """What ``eval.py --datasets DATASET --predictions tmp_path/pred`` writes: the dataset's
    result in summary.json, with ``table`` (table.md)."""
    out = tmp_path / "out"
    summary = evaluate(out, [dataset], {dataset: str(root)}, predictions=tmp_path / "pred",
                       space=space)  # fmt: skip
    return summary["datasets"][dataset] | {"table": (out / "table.md").read_text()}


@pytest.mark.parametrize("dataset, options", [("eth3d", {}), ("sintel", {"layout": "release"})])
def test_rel_at_the_gt_resolution_is_the_hand_computed_value(tmp_path, dataset, options):
    truth = write_fixture(dataset, tmp_path / dataset, **options)
    expected = []
    for sample_id in truth["ids"]:
        depth, mask = truth["depth_m"][sample_id], truth["mask"][sample_id]
        valid = mask & (depth < 72.0)
        # 1.2x too far on the first 40 % of the valid pixels, right on the rest: the median
        # scale is 1 (the majority), so rel = 0.2 * (share of wrong pixels).
        factor = np.ones_like(depth)
        wrong = np.flatnonzero(valid)[: int(0.4 * valid.sum())]
        factor.flat[wrong] = 1.2
        prediction = np.where(mask, depth, 1.0) * factor * 3.0
        (tmp_path / "pred" / dataset).mkdir(parents=True, exist_ok=True)
        np.save(tmp_path / "pred" / dataset / f"{sample_id}.npy", prediction.astype(np.float32))
        expected.append(0.2 * len(wrong) / valid.sum())
    summary = _eval(tmp_path, dataset, truth["root"], "depth")
    assert summary["scale"]["rel"] == pytest.approx(np.mean(expected), rel=1e-4)
    assert f"{dataset} rel" in summary["table"]


def test_eth3d_is_scored_on_the_quarter_resolution_gt(tmp_path):
    truth = write_fixture("eth3d", tmp_path / "eth3d")
    for sample_id in truth["ids"]:
        (tmp_path / "pred" / "eth3d").mkdir(parents=True, exist_ok=True)
        # A prediction at the full image's resolution (4x the GT) is resized down to the GT.
        depth = np.kron(np.where(truth["mask"][sample_id], truth["depth_m"][sample_id], 1.0),
                        np.ones((4, 4), np.float32))  # fmt: skip
        np.save(tmp_path / "pred" / "eth3d" / f"{sample_id}.npy", depth.astype(np.float32))
    out = tmp_path / "out"
    summary = _eval(tmp_path, "eth3d", truth["root"], "depth")
    rows = (out / "eth3d.csv").read_text().splitlines()
    num_valid = [int(line.split(",")[1]) for line in rows[1:]]
    assert num_valid == [int(truth["mask"][i].sum()) for i in truth["ids"]]
    assert summary["num_samples"] == 3


class _Recorder(torch.nn.Module):
    """A "model" predicting a constant log depth; it keeps every input it is given."""

    output_space = "log_depth"

    def __init__(self) -> None:
        super().__init__()
        self.inputs: list[torch.Tensor] = []

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        self.inputs.append(image.clone())
        return torch.full((image.shape[0], 1, *image.shape[-2:]), 0.3)


def test_eth3d_network_sees_the_full_image_resized_and_scores_sit_on_the_gt_grid(tmp_path):
    truth = write_fixture("eth3d", tmp_path / "eth3d", num=2)
    dataset = build_dataset("eth3d", truth["root"], truth["split"])
    model = _Recorder()
    result = evaluate_model(model, dataset, short_side=64, return_rows=True, progress=False)
    for sample_id, seen, row in zip(truth["ids"], model.inputs, result["rows"], strict=True):
        # The official path: the 192x256 JPEG, decoded, straight to the network size by cv2
        # bilinear (shorter side 64, the other 85.3 -> 96); the GT is 48x64.
        bgr = cv2.imread(str(truth["image_files"][sample_id]), cv2.IMREAD_UNCHANGED)
        full = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0
        assert full.shape[:2] == (192, 256) and truth["depth_m"][sample_id].shape == (48, 64)
        expected = cv2.resize(full, (96, 64), interpolation=cv2.INTER_LINEAR)
        assert torch.equal(seen[0], torch.from_numpy(expected).permute(2, 0, 1))
        # Scored on the 48x64 GT: a constant prediction, scale-aligned by the lower median of
        # log d* over the valid GT pixels, gives rel = mean |m - d*| / d* there.
        depth = truth["depth_m"][sample_id].astype(np.float64)
        valid = truth["mask"][sample_id] & (depth < 72.0)
        logs = np.sort(np.log(depth[valid]))
        median = np.exp(logs[(len(logs) - 1) // 2])
        assert row["num_valid"] == valid.sum() < 48 * 64
        rel = np.mean(np.abs(median - depth[valid]) / depth[valid])
        assert row["scale_rel"] == pytest.approx(rel, rel=1e-5)


def test_a_coarser_gt_refuses_the_training_transforms(tmp_path):
    truth = write_fixture("eth3d", tmp_path / "eth3d", num=1)
    with pytest.raises(ValueError, match="4x coarser grid"):
        build_dataset("eth3d", truth["root"], truth["split"], transform=lambda s, rng: s)


def write_diw_predictions(tmp_path: Path) -> dict:
    """The DIW fixture under ``tmp_path/diw`` and disparity predictions under ``tmp_path/pred``
    that order images 0 and 1 right, image 2 wrongly (WHDR 1/3)."""
    truth = write_diw(tmp_path / "diw")
    (tmp_path / "pred" / "diw").mkdir(parents=True)
    for k, sample_id in enumerate(truth["ids"]):
        ya, xa, yb, xb, rel = truth["pairs"][sample_id]
        disparity = np.ones(DIW_SIZES[k], np.float32)  # at the image's size: no resize
        # Nearer = larger disparity: right on images 0 and 1, wrong on image 2.
        a_nearer = (rel < 0) != (k == 2)
        disparity[(ya, xa) if a_nearer else (yb, xb)] = 2.0
        np.save(tmp_path / "pred" / "diw" / f"{sample_id}.npy", disparity)
    return truth


def test_diw_whdr_reaches_summary_and_table(tmp_path):
    truth = write_diw_predictions(tmp_path)
    summary = _eval(tmp_path, "diw", truth["root"], "disparity")
    assert summary["headline"] == "whdr"
    assert summary["scale_shift"]["whdr"] == pytest.approx(1 / 3)
    assert "diw WHDR" in summary["table"] and "0.333" in summary["table"]
