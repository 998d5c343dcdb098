"""The default inference path runs the layout each model family infers fastest in (measured:
docs/results/latency_layout.json), whoever builds or loads the model; the trainer keeps its own
setting. The speed itself is guarded by ``scripts/benchmark_latency.py --guard``."""

from __future__ import annotations

import pytest
import torch

from gp2.models import build_model, load_model, predict, save_model
from gp2.models.inference import inference_layout, optimize_for_inference
from gp2.models.io import load_eval_model

# The families measured: NHWC for the LRN presets and the U-Net, NCHW for LeReS.
EXPECTED_CHANNELS_LAST = {
    "lite0_lrn": True,
    "b5_lrn": True,
    "small_lrn": True,
    "tiny_lrn": True,
    "unet_small": True,
    "leres_resnext101": False,
}


@pytest.mark.parametrize("name", sorted(EXPECTED_CHANNELS_LAST))
def test_build_model_returns_the_measured_fast_layout(name):
    model = build_model(name)
    assert model.channels_last is EXPECTED_CHANNELS_LAST[name]
    assert inference_layout(model) is EXPECTED_CHANNELS_LAST[name]
    # One rule for both paths: the fast path picks the same layout.
    assert optimize_for_inference(model, frozen_graph=False).channels_last is model.channels_last


def test_leres_with_pcm_takes_the_layout_of_its_depth_network():
    model = build_model("leres_pcm", num_points=256, width=8, grid=8)
    assert model.channels_last is False and model.depth_model.channels_last is False


def test_loaded_models_come_back_in_the_fast_layout_whatever_they_were_saved_in(tmp_path):
    torch.manual_seed(0)
    model = build_model("tiny_lrn")
    model.channels_last = False  # e.g. trained with model.channels_last=false
    path = save_model(tmp_path / "tiny.pt", model)
    torch.save(model.state_dict(), tmp_path / "bare.pt")
    for loaded in (
        load_model(path),
        load_eval_model(path),
        load_eval_model(model_name="tiny_lrn", weights=tmp_path / "bare.pt"),
    ):
        assert loaded.channels_last is True
        image = torch.rand(3, 64, 96)
        # NHWC and NCHW agree to float rounding only (measured 1.2e-7 here).
        torch.testing.assert_close(
            predict(loaded, image)["log_depth"], predict(model, image)["log_depth"],
            rtol=0, atol=1e-6,
        )  # fmt: skip
