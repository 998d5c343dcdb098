"""Bad input to predict, the losses, training and evaluation: refused clearly or named."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from gp2.config import from_dict
from gp2.data import build_dataset
from gp2.data.base import SkipLog
from gp2.engine.trainer import Trainer
from gp2.errors import BadSamplesError
from gp2.evaluation.predictions import model_predictor
from gp2.geometry import log_depth_to_disparity
from gp2.losses import core
from gp2.losses.core import utss_loss
from gp2.losses.midas import midas_ssi_loss
from gp2.models import build_model, save_model
from gp2.models.inference import predict
from tests.fixtures import eval_datasets as efx
from tests.fixtures import train_datasets as tfx
from tests.test_eval_e2e import evaluate
from tests.test_trainer import tiny_tree

NUM_BAD = 5


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return build_model("tiny_lrn").eval()


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def test_an_extreme_aspect_ratio_is_refused_or_downscaled_within_seconds(model):
    image = np.zeros((2, 3000, 3), np.uint8)
    start = time.perf_counter()
    with pytest.raises(ValueError, match=r"2x3000 image needs a 384x576000 .*max_pixels"):
        predict(model, image)
    assert time.perf_counter() - start < 1.0
    with pytest.warns(UserWarning, match="short_side=32"):
        out = predict(model, image, too_large="downscale")
    assert out["depth"].shape == (2, 3000) and time.perf_counter() - start < 20.0
    sample = {"image": torch.zeros(3, 2, 3000)}
    with pytest.raises(ValueError, match="max_pixels"):  # the evaluation's predictor too
        model_predictor(model)([sample])


@pytest.mark.parametrize(
    ("image", "options", "message"),
    [
        (np.full((8, 8, 3), 200.0, np.float32), {}, r"float image must be RGB in \[0, 1\]"),
        (np.full((8, 8, 3), np.nan, np.float32), {}, "NaN"),
        (np.zeros((0, 8, 3), np.uint8), {}, "empty"),
        (np.zeros((8, 8, 3), np.uint8), {"short_side": 0}, "must be > 0"),
        (np.zeros((8, 8, 3), np.uint8), {"short_side": -32}, "must be > 0"),
    ],
)
def test_predict_refuses_bad_images_and_sizes(model, image, options, message):
    with pytest.raises(ValueError, match=message):
        predict(model, image, **options)


def test_a_float_image_in_0_1_still_matches_uint8(model):
    image = np.random.default_rng(0).integers(0, 256, (32, 48, 3), dtype=np.uint8)
    as_float = predict(model, image.astype(np.float32) / 255.0)["log_depth"]
    assert torch.allclose(predict(model, image)["log_depth"], as_float, atol=1e-6)


@pytest.mark.parametrize("loss", [utss_loss, midas_ssi_loss])
def test_disparity_losses_stay_finite_far_out_and_exact_in_range(loss, monkeypatch):
    torch.manual_seed(0)
    target = torch.rand(2, 1, 16, 16) + 0.1
    mask = torch.ones(2, 1, 16, 16, dtype=torch.bool)
    far = torch.randn(2, 1, 16, 16)
    far[0, 0, :4] = -100.0  # exp(100) overflows float32
    far[1, 0, :4] = 95.0
    far.requires_grad_(True)
    values = loss(far, target, mask)
    values.sum().backward()
    assert torch.isfinite(values).all() and torch.isfinite(far.grad).all()
    # inside the clamp the values and gradients are those of the plain exp(-log_depth), to 0 ulp
    near = (torch.randn(2, 1, 16, 16) * 5.0).requires_grad_(True)
    clamped = loss(near, target, mask)
    (grad_clamped,) = torch.autograd.grad(clamped.sum(), near)
    monkeypatch.setattr(core, "safe_disparity", log_depth_to_disparity)
    monkeypatch.setattr("gp2.losses.midas.safe_disparity", log_depth_to_disparity)
    plain = loss(near, target, mask)
    (grad_plain,) = torch.autograd.grad(plain.sum(), near)
    assert torch.equal(clamped, plain) and torch.equal(grad_clamped, grad_plain)


def _corrupt_redweb(root: Path) -> tuple[dict, set[str]]:
    truth = tfx.write_redweb(root, num=8, height=64, width=64)
    bad = [truth["file"][sample_id] for sample_id in truth["ids"][:NUM_BAD]]
    for path in bad:
        _truncate(path)
    return truth, {str(p) for p in bad}


def test_five_corrupt_training_files_are_all_named_in_skipped_tsv(tmp_path, capsys):
    truth, bad = _corrupt_redweb(tmp_path / "rw")
    dataset = build_dataset("redweb", truth["root"], "train", on_error="skip")
    dataset.skip_log = SkipLog(tmp_path / "skipped.tsv")
    for index in range(len(dataset)):
        dataset[index]
    assert {path for _, path, _ in dataset.skip_log.entries()} == bad
    header, *lines = (tmp_path / "skipped.tsv").read_text().splitlines()
    assert header == "dataset\tpath\treason" and all(line.count("\t") == 2 for line in lines)
    # the trainer points its datasets at run_dir/skipped.tsv and sums it up on the console
    run = tiny_tree(tmp_path / "run", 2, data={"max_skip_fraction": 1.0})
    run["data"]["train"] = [{"name": "redweb", "root": str(truth["root"])}]
    Trainer(from_dict(run)).fit()
    logged = SkipLog(tmp_path / "run" / "skipped.tsv").entries()
    assert logged and {path for _, path, _ in logged} <= bad
    assert f"skipped {len(logged)} unreadable samples" in capsys.readouterr().out


def test_five_corrupt_eval_files_are_named_in_one_error_or_skipped_and_listed(tmp_path, capsys):
    truth = efx.write_fixture("tum", tmp_path / "tum", num=7)
    bad = [truth["files"][sample_id] for sample_id in truth["ids"][:NUM_BAD]]
    for path in bad:
        _truncate(path)
    checkpoint = save_model(tmp_path / "tiny.pt", build_model("tiny_lrn"))
    flags = {"checkpoint": checkpoint, "short_side": 64}
    with pytest.raises(BadSamplesError, match=f"{NUM_BAD} of 7 samples") as err:
        evaluate(tmp_path / "out", ["tum"], {"tum": str(truth["root"])}, **flags)
    assert all(str(path) in str(err.value) for path in bad)
    evaluate(tmp_path / "out", ["tum"], {"tum": str(truth["root"])}, on_bad="skip", **flags)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())["datasets"]["tum"]
    assert summary["num_samples"] == 7 - NUM_BAD and len(summary["bad_samples"]) == NUM_BAD
    assert all(any(str(p) in line for line in summary["bad_samples"]) for p in bad)
    out = capsys.readouterr().out
    assert f"over {summary['num_scored']} of 2 samples; {NUM_BAD} unreadable" in out
