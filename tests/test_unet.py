"""The small U-Net (gp2/models/unet.py): contract, gradients, size (CPU, well under a second)."""

from __future__ import annotations

import pytest
import torch

from gp2.models import build_model
from gp2.models.unet import UNetDecoder, UNetEncoder

NAME = "unet_small"


def num_params(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def test_preset_predicts_log_depth_at_input_size():
    torch.manual_seed(0)
    model = build_model(NAME)
    assert model.output_space == "log_depth"
    assert model.config == {"name": NAME}
    log_depth = model(torch.rand(2, 3, 32, 64))
    assert log_depth.shape == (2, 1, 32, 64) and log_depth.dtype == torch.float32
    assert log_depth.is_contiguous()


def test_every_parameter_gets_a_gradient():
    torch.manual_seed(0)
    model = build_model(NAME)
    model(torch.rand(2, 3, 64, 64)).square().mean().backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not p.grad.any()]
    assert missing == []


def test_parameter_count_and_levels():
    model = build_model(NAME)
    assert num_params(model) == 878_017
    assert model.backbone.channels == [16, 32, 48, 64, 96, 128]
    assert model.backbone.reductions == [1, 2, 4, 8, 16, 32]


def test_coarsest_level_sees_the_whole_image():
    """A change in one corner moves the prediction in the opposite corner (global context).
    Train mode: with untrained running statistics, eval-mode BN shrinks signals ~1e-5 over
    the 20 layers, which would hide the path."""
    torch.manual_seed(0)
    model = build_model(NAME).train()
    image = torch.rand(1, 3, 64, 64)
    other = image.clone()
    other[..., :8, :8] = 1.0 - other[..., :8, :8]
    with torch.no_grad():
        change = (model(image) - model(other))[..., -8:, -8:].abs().max()
    assert change > 1e-4


def test_channels_last_gives_the_same_prediction():
    torch.manual_seed(0)
    model = build_model(NAME).eval()
    image = torch.rand(2, 3, 32, 32)
    with torch.no_grad():
        model.channels_last = False
        plain = model(image)
        model.channels_last = True
        nhwc = model(image)
    torch.testing.assert_close(plain, nhwc, rtol=1e-4, atol=1e-5)


def test_bad_configurations_are_refused():
    with pytest.raises(ValueError, match="widths"):
        UNetEncoder([16], depth=2)
    with pytest.raises(ValueError, match="feature maps"):
        UNetDecoder([8, 16, 32])([torch.zeros(1, 8, 4, 4)])
