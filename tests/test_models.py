"""Model presets, inference and checkpoints (CPU, seconds); the registry-wide forward/backward
contract of every model is in test_contracts.py."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gp2.models import (
    CRPBlock,
    build_model,
    load_model,
    model_names,
    network_input_size,
    predict,
    save_model,
)
from gp2.models.zoo import B5_CHANNELS, LITE0_CHANNELS


def num_params(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


@pytest.fixture(scope="module")
def b5():
    """B5-LRN is big (28.9 M): build it once for this file."""
    return build_model("b5_lrn")


def test_registry_lists_presets_and_miss_names_them():
    assert {"lite0_lrn", "b5_lrn", "tiny_lrn", "small_lrn"} <= set(model_names())
    with pytest.raises(KeyError, match="lite0_lrn.*Known model"):
        build_model("lite0_lrm")


def test_b5_forward_channels_and_params(b5):
    assert b5.backbone.channels == B5_CHANNELS == [48, 40, 64, 176, 512]
    assert b5.backbone.reductions == [2, 4, 8, 16, 32]
    assert num_params(b5) == pytest.approx(28.9e6, rel=0.01)
    with torch.no_grad():
        out = b5.eval()(torch.rand(1, 3, 64, 64))
    assert out.shape == (1, 1, 64, 64) and torch.isfinite(out).all()


def test_lite0_channels_and_params():
    model = build_model("lite0_lrn")
    assert model.backbone.channels == LITE0_CHANNELS == [16, 24, 40, 80, 320]
    assert model.backbone.reductions == [2, 4, 8, 16, 32]
    assert num_params(model) == pytest.approx(3.55e6, rel=0.01)


def test_tiny_and_small_sizes():
    assert num_params(build_model("tiny_lrn")) < 10_000
    assert 1e5 < num_params(build_model("small_lrn")) < 2e6


def test_input_must_be_multiple_of_32():
    with pytest.raises(ValueError, match="multiple of 32"):
        build_model("tiny_lrn")(torch.rand(1, 3, 48, 64))


def test_channels_last_is_a_layout_switch_only():
    model = build_model("tiny_lrn").eval()
    assert model.channels_last is True, "built for inference (test_inference_layout.py)"
    image = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        model.channels_last = True
        fast = model(image)
        model.channels_last = False
        plain = model(image)
    torch.testing.assert_close(fast, plain, rtol=1e-5, atol=1e-6)
    assert fast.is_contiguous()


def test_crp_returns_mean_of_five_terms():
    # Identity convs and identity BN: on a constant map each stage multiplies by a = 1/sqrt(1+eps).
    block = CRPBlock(3, num_stages=4).eval()
    for conv_bn in [block.adapt, *block.stages]:
        torch.nn.init.dirac_(conv_bn[0].weight)
    a = 1.0 / np.sqrt(1.0 + block.adapt[1].eps)
    expected = 2.0 * sum(a**k for k in range(1, 6)) / 5.0
    out = block(torch.full((1, 3, 8, 8), 2.0))
    torch.testing.assert_close(out, torch.full_like(out, expected))


def test_network_size_short_side_and_multiple():
    assert network_input_size(481, 643) == (384, 512)
    assert network_input_size(643, 481) == (512, 384)
    assert network_input_size(100, 100, short_side=64) == (64, 64)


def test_predict_any_size_numpy_and_points():
    model = build_model("tiny_lrn")
    image = np.random.default_rng(0).integers(0, 256, (481, 643, 3), dtype=np.uint8)
    k = np.array([[500.0, 0, 321], [0, 500.0, 240], [0, 0, 1]], dtype=np.float32)
    out = predict(model, image, intrinsics=k, short_side=64)
    assert out["depth"].shape == out["log_depth"].shape == (481, 643)
    assert out["points"].shape == (481, 643, 3)
    assert (out["depth"] > 0).all()
    torch.testing.assert_close(out["points"][..., 2], out["depth"])
    torch.testing.assert_close(out["depth"], out["log_depth"].exp())
    assert model.training, "predict must restore the training mode"


def test_predict_batch_tensor_matches_forward_at_network_input_size():
    model = build_model("tiny_lrn").eval()
    image = torch.rand(2, 3, 64, 96)
    out = predict(model, image, short_side=64)
    assert out["log_depth"].shape == (2, 1, 64, 96)
    with torch.no_grad():
        torch.testing.assert_close(out["log_depth"], model(image))


def test_save_load_round_trip_identical(tmp_path):
    torch.manual_seed(0)
    model = build_model("lite0_lrn")
    model(torch.rand(2, 3, 64, 64))  # move BN running stats off their init
    model.eval()
    path = save_model(tmp_path / "ckpt" / "m.pt", model, step=7)
    assert sorted(p.name for p in path.parent.iterdir()) == ["m.pt"], "no temporary file left"
    loaded = load_model(path)
    image = torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        assert torch.equal(model(image), loaded(image))
    raw = torch.load(path, weights_only=True)
    assert raw["model_config"] == {"name": "lite0_lrn"} and raw["step"] == 7


def test_load_errors_are_clear(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        load_model(tmp_path / "nope.pt")
    torch.save({"weights": {}}, tmp_path / "plain.pt")
    with pytest.raises(ValueError, match="model_config"):
        load_model(tmp_path / "plain.pt")
    payload = {"model_config": {"name": "small_lrn"}, "model": build_model("tiny_lrn").state_dict()}
    torch.save(payload, tmp_path / "other.pt")
    with pytest.raises(ValueError, match=r"does not fit model 'small_lrn'.*shape"):
        load_model(tmp_path / "other.pt")


def test_load_strips_wrapper_prefixes(tmp_path):
    model = build_model("tiny_lrn").eval()
    state = {f"module._orig_mod.{k}": v for k, v in model.state_dict().items()}
    torch.save({"model_config": {"name": "tiny_lrn"}, "model": state, "step": 3}, tmp_path / "l.pt")
    image = torch.rand(1, 3, 32, 32)
    with torch.no_grad():
        assert torch.equal(load_model(tmp_path / "l.pt")(image), model(image))


def test_max_pool5_is_the_5x5_pool():
    from gp2.models.lrn import max_pool5

    x = torch.randn(2, 3, 17, 23)
    expected = torch.nn.functional.max_pool2d(x, 5, 1, 2)
    assert torch.equal(max_pool5(x), expected)
    assert torch.equal(max_pool5(x.contiguous(memory_format=torch.channels_last)), expected)


@pytest.mark.parametrize("name", ["small_lrn", "lite0_lrn"])
def test_optimize_for_inference_folds_bn_and_keeps_outputs(name):
    from gp2.models.inference import FrozenGraph, optimize_for_inference

    torch.manual_seed(0)
    model = build_model(name)
    model(torch.rand(2, 3, 64, 64))  # non-trivial BN statistics
    model.eval()
    fast = optimize_for_inference(model)
    # Lite0's preset asks for a frozen graph (measured faster, docs/results/latency.json).
    assert isinstance(fast, FrozenGraph) == (name == "lite0_lrn")
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fast.modules())
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules()), "original untouched"
    image = torch.rand(1, 3, 64, 96)
    with torch.inference_mode():
        torch.testing.assert_close(fast(image), model(image), rtol=1e-4, atol=1e-5)
