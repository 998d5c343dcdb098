"""Model presets and the ``build_model`` entry point.

A preset is a function ``preset(pretrained=None, **kw) -> nn.Module`` registered with
``@MODELS.register("name")``; the module predicts ``log_depth`` and says so in ``output_space``.
:func:`build_model` attaches ``.config = {"name": name, **kw}`` so that a checkpoint can rebuild
the model without anything else. Other model families (``leres.py``, ``pcm.py``) register their
presets the same way; ``gp2.models`` imports every module of the package.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from torch import nn

from gp2.models.backbones import STEM, ConvEncoder, TimmTaps
from gp2.models.lrn import DepthModel, LRNDecoder
from gp2.models.unet import UNetDecoder, UNetEncoder
from gp2.registry import MODELS

# The official GP² levels (docs/design.md §5, §10): timm block indices or the stem.
LITE0_TAPS = (0, 1, 2, 3, 6)
B5_TAPS = (STEM, 1, 2, 4, 6)
LITE0_CHANNELS = [16, 24, 40, 80, 320]
B5_CHANNELS = [48, 40, 64, 176, 512]


def build_model(name: str, pretrained: str | None = None, **kw: Any) -> nn.Module:
    """Build the registered model ``name``.

    Args:
        name: a registered preset (see :func:`model_names`); a miss lists the known names.
        pretrained: path of a local backbone weights file (timm layout, ``.pth``/``.safetensors``),
            or None for random init. Not stored in ``config``: checkpoints carry all weights.
        **kw: preset options; stored in ``config``, so they must be plain Python values.
    """
    model = MODELS.get(name)(pretrained=pretrained, **kw)
    model.config = {"name": name, **kw}
    return model


def model_names() -> list[str]:
    """Every registered model name, sorted."""
    return MODELS.names()


def _create_lrn(
    backbone: nn.Module, num_stages: int = 4, expect_channels: Sequence[int] | None = None
) -> DepthModel:
    """The one LRN builder: an encoder exposing ``channels`` + the GP² decoder sized from them."""
    if expect_channels is not None and list(backbone.channels) != list(expect_channels):
        raise AssertionError(f"encoder levels {backbone.channels} != official {expect_channels}")
    return DepthModel(backbone, LRNDecoder(backbone.channels, num_stages))


@MODELS.register("lite0_lrn")
def lite0_lrn(pretrained: str | None = None, num_stages: int = 4) -> DepthModel:
    """GP² Lite0-LRN (3.55 M params): timm ``tf_efficientnet_lite0``, levels [16,24,40,80,320]."""
    encoder = TimmTaps("tf_efficientnet_lite0", LITE0_TAPS, pretrained)
    return _create_lrn(encoder, num_stages, LITE0_CHANNELS)


@MODELS.register("b5_lrn")
def b5_lrn(pretrained: str | None = None, num_stages: int = 4) -> DepthModel:
    """GP² B5-LRN (28.9 M params): timm ``tf_efficientnet_b5``, levels [48,40,64,176,512]."""
    encoder = TimmTaps("tf_efficientnet_b5", B5_TAPS, pretrained)
    return _create_lrn(encoder, num_stages, B5_CHANNELS)


@MODELS.register("small_lrn")
def small_lrn(pretrained: str | None = None, num_stages: int = 4) -> DepthModel:
    """Fast CPU model for the demo and the UTS-ratio ablation at ~128x128 (random init)."""
    _no_weights("small_lrn", pretrained)
    encoder = ConvEncoder(widths=(16, 32, 48, 64, 96), depths=(0, 1, 1, 1, 1))
    return _create_lrn(encoder, num_stages)


@MODELS.register("tiny_lrn")
def tiny_lrn(pretrained: str | None = None, num_stages: int = 4) -> DepthModel:
    """A few thousand parameters, for tests: forward + backward in milliseconds."""
    _no_weights("tiny_lrn", pretrained)
    return _create_lrn(ConvEncoder(widths=(4, 4, 8, 8, 8), depths=(0, 0, 0, 0, 0)), num_stages)


@MODELS.register("unet_small")
def unet_small(pretrained: str | None = None) -> DepthModel:
    """0.88 M-param U-Net, levels [16,32,48,64,96,128] at strides 1..32 (random init): learns
    room geometry fastest per CPU-second at 32x32 (issue #12; gp2/models/unet.py says why)."""
    _no_weights("unet_small", pretrained)
    widths = (16, 32, 48, 64, 96, 128)
    return DepthModel(UNetEncoder(widths, depth=2), UNetDecoder(widths, depth=1))


def _no_weights(name: str, pretrained: str | None) -> None:
    if pretrained is not None:
        raise ValueError(f"{name} has no pretrained backbone; got pretrained={pretrained!r}")
