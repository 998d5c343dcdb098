"""leres_resnext101 contract tests. ResNeXt101 is big (115 M params): built once for this file."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from gp2.models import build_model, load_model, model_names, save_model
from gp2.models.inference import (
    FrozenGraph,
    WinogradConv2d,
    optimize_for_inference,
    winograd_applies,
)
from gp2.models.leres import (
    FTB,
    LERES_CHANNELS,
    OFFICIAL_DEPTH_OFFSET,
    LeReSDecoder,
    official_parameter_count,
    raw_to_log_depth,
)
from gp2.models.pcm import PCM, LeReSPCM, normalize_depth

# timm resnext101_32x8d without its 1000-way classifier (docs/design.md §10).
OFFICIAL_ENCODER_PARAMS = 86.74e6


def num_params(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


@pytest.fixture(scope="module")
def leres():
    torch.manual_seed(0)
    return build_model("leres_resnext101")


def test_registered_with_config_and_output_space(leres):
    assert {"leres_resnext101", "leres_pcm"} <= set(model_names())
    assert leres.output_space == "log_depth"
    assert leres.config == {"name": "leres_resnext101"}


def test_channels_reductions_and_parameter_count(leres):
    assert leres.backbone.channels == LERES_CHANNELS == [256, 512, 1024, 2048]
    assert leres.backbone.reductions == [4, 8, 16, 32]
    total, encoder = num_params(leres), num_params(leres.backbone)
    print(f"\nleres_resnext101: {total / 1e6:.2f} M params (encoder {encoder / 1e6:.2f} M, "
          f"decoder {(total - encoder) / 1e6:.2f} M); official DepthNet layer list: "
          f"{official_parameter_count() / 1e6:.2f} M")  # fmt: skip
    assert total == official_parameter_count()
    assert encoder == pytest.approx(OFFICIAL_ENCODER_PARAMS, rel=1e-3)


def test_forward_backward_contract(leres):
    leres.train()
    image = torch.rand(2, 3, 64, 64)
    log_depth = leres(image)
    assert log_depth.shape == (2, 1, 64, 64) and torch.isfinite(log_depth).all()
    log_depth.mean().backward()
    grads = {n: p.grad for n, p in leres.named_parameters()}
    assert all(g is not None and torch.isfinite(g).all() for g in grads.values())
    # The min pixel's gradient reaches every layer: the output mapping is differentiable.
    assert grads["backbone.conv1.weight"].abs().sum() > 0
    assert grads["decoder.outconv.adapt_conv.3.bias"].abs().sum() > 0
    leres.zero_grad(set_to_none=True)


def test_official_output_is_min_shifted_depth_per_image(leres):
    leres.eval()
    image = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        raw = leres.decoder.raw(leres.backbone((image - leres.mean) / leres.std))
        depth = leres(image).exp()
    expected = raw - raw.amin(dim=(1, 2, 3), keepdim=True) + OFFICIAL_DEPTH_OFFSET
    torch.testing.assert_close(depth, expected, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(depth.amin(dim=(1, 2, 3)), torch.full((2,), 0.01))
    torch.testing.assert_close(raw_to_log_depth(raw, "log_depth"), raw)


def test_ftb_rectifies_its_skip_like_the_official_inplace_relu():
    torch.manual_seed(0)
    block = FTB(4, 6).eval()
    x = torch.randn(1, 4, 8, 8)
    with torch.no_grad():
        # Official order: x = conv1(x); x = x + conv_branch(x), the branch opening with an
        # in-place ReLU on x itself.
        y = block.conv1(x)
        official_branch = nn.Sequential(nn.ReLU(inplace=True), *list(block.conv_branch)[1:])
        expected = torch.relu(y + official_branch(y))
        torch.testing.assert_close(block(x), expected)
        assert (y >= 0).all(), "the official in-place ReLU rectified the skip"


def test_decoder_strides_and_output_choice():
    decoder = LeReSDecoder(output="log_depth").eval()
    feats = [torch.randn(1, c, 64 // r, 64 // r) for c, r in zip(LERES_CHANNELS, (4, 8, 16, 32))]
    with torch.no_grad():
        assert decoder(feats).shape == (1, 1, 64, 64)
    with pytest.raises(ValueError, match="output must be one of"):
        LeReSDecoder(output="depth")


def test_fast_path_matches_eager(leres):
    # 96x128: the /4 and /2 decoder maps reach WINOGRAD_MIN_PIXELS, so NNPACK's Winograd runs in
    # ffm0 and the head as it does at 384x384 (and the eval-mode BN folds into the convs). The
    # decoder asks for a frozen graph (LeReSDecoder.fast_graph): one is built per input shape.
    leres.eval()
    fast = optimize_for_inference(leres)
    assert isinstance(fast, FrozenGraph) and fast.output_space == "log_depth"
    assert not any(isinstance(m, nn.BatchNorm2d) for m in fast.modules())
    assert not fast.channels_last  # LeReS asks for NCHW (LeReSDecoder.fast_layout)
    winograd = [n for n, m in fast.module.named_modules() if isinstance(m, WinogradConv2d)]
    assert "decoder.ffm0.ftb1.conv1" in winograd and "decoder.outconv.adapt_conv.0" in winograd
    assert not any(n.startswith("backbone") for n in winograd)  # grouped / 1x1 / strided
    image = torch.rand(1, 3, 96, 128)
    with torch.inference_mode():
        diff = (fast(image) - leres(image)).abs().max().item()
    # The fast path promises < 1e-4 in log-depth (gp2.models.inference); measured 1.4e-6 here,
    # 3.3e-6 at 384x384.
    assert diff < 1e-5
    assert list(fast.build_seconds) == ["1x3x96x128"]


@pytest.mark.slow  # a second graph build (~5 s); tests/test_inference_frozen.py covers two shapes
def test_fast_path_builds_a_graph_per_shape_and_matches_eager_at_each(leres):
    leres.eval()
    fast = optimize_for_inference(leres)
    for size in ((64, 96), (128, 96)):
        image = torch.rand(2, 3, *size)
        with torch.no_grad():
            diff = (fast(image) - leres(image)).abs().max().item()
        assert diff < 1e-5  # measured 1.4e-6 and 1.9e-6
    assert list(fast.build_seconds) == ["2x3x64x96", "2x3x128x96"]


def test_winograd_conv_matches_conv_and_falls_back_on_small_maps():
    torch.manual_seed(0)
    conv = nn.Conv2d(32, 24, 3, padding=1).eval()
    fast = WinogradConv2d(conv, min_pixels=48 * 48)
    big, small = torch.randn(2, 32, 48, 56), torch.randn(1, 32, 40, 40)
    with torch.inference_mode():
        expected = conv(big)
        # Winograd rounds differently: ~1e-6 relative here, not bit-identical.
        torch.testing.assert_close(fast(big), expected, rtol=0, atol=2e-5)
        assert not torch.equal(fast(big), expected) or not torch.backends.nnpack.is_available()
        assert torch.equal(fast(small), conv(small))  # below min_pixels: the conv itself
    assert winograd_applies(conv)
    for other in (
        nn.Conv2d(32, 32, 3, padding=1, groups=32),
        nn.Conv2d(32, 32, 3, stride=2, padding=1),
        nn.Conv2d(32, 32, 1),
        nn.Conv2d(32, 1, 3, padding=1),
        nn.Conv2d(32, 32, 3, padding=1, dilation=2),
    ):
        assert not winograd_applies(other)
        with pytest.raises(ValueError, match="dense 3x3 stride-1"):
            WinogradConv2d(other)


def test_save_load_round_trip_identical(leres, tmp_path):
    leres.eval()
    path = save_model(tmp_path / "leres.pt", leres)
    loaded = load_model(path)
    assert loaded.config == leres.config
    image = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        torch.testing.assert_close(loaded(image), leres(image), rtol=0, atol=0)


def test_pcm_chain_on_leres_identity_pcm_gives_normalised_depth(leres):
    # An untrained PCM is the identity (alpha = 1, shift = 0): the chain only normalises.
    model = LeReSPCM(leres, PCM(num_points=256, width=8, grid=8)).eval()
    image = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        out = model.infer(image)
        depth = leres(image).exp()
    torch.testing.assert_close(out["depth"], normalize_depth(depth))
    torch.testing.assert_close(out["shift"], torch.zeros(1))
    # 60° vertical FOV on a 64-pixel-high map: f = 32 / tan(30°) = 32 sqrt(3).
    torch.testing.assert_close(out["focal_px"], torch.tensor([32.0 * 3**0.5]))
    torch.testing.assert_close(out["log_depth"], out["depth"].log())


def test_fast_path_keeps_channels_last_for_models_without_an_nchw_request():
    fast = optimize_for_inference(build_model("tiny_lrn"))
    assert fast.channels_last
    assert not any(isinstance(m, WinogradConv2d) for m in fast.modules())
