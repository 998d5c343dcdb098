"""Model presets and the ``build_model`` entry point.

A preset is a function ``preset(pretrained=None, **kw) -> nn.Module`` registered with
``@MODELS.register("name")``; the module predicts ``log_depth`` and says so in ``output_space``.
``pretrained`` is a choice of :mod:`gp2.models.pretrained` (``none``, ``imagenet``,
``timm:<name>.<tag>``, a file); an encoder that loads weights records ``pretrained_info``.
:func:`build_model` attaches ``.config = {"name": name, **kw}`` so that a checkpoint can rebuild
the model without anything else, and ``.pretrained_info`` (what the encoder started from).
Other model families (``leres.py``, ``pcm.py``) register their presets the same way;
``gp2.models`` imports every module of the package.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any

from torch import nn

from gp2.errors import ConfigError
from gp2.models.backbones import STEM, ConvEncoder, Tap, TimmTaps
from gp2.models.inference import use_inference_layout
from gp2.models.lrn import DepthModel, LRNDecoder
from gp2.models.pretrained import KEY, NONE, wants_weights
from gp2.models.unet import UNetDecoder, UNetEncoder
from gp2.registry import MODELS

# The official GP² levels (docs/design.md §5, §10): timm stage indices, (stage, block) or the
# stem. MobileNetV2: torchvision's features split before each stride-2 block, the last conv
# left out (timm's mobilenetv2_100 is the same network). B0–B5: segmentation_models_pytorch
# 0.1.0's cuts (its stage_idxs), whose B0 /16 level is the first block of stage 4.
LITE0_TAPS = (0, 1, 2, 3, 6)
B5_TAPS = (STEM, 1, 2, 4, 6)
LITE0_CHANNELS = [16, 24, 40, 80, 320]
B5_CHANNELS = [48, 40, 64, 176, 512]


@dataclass(frozen=True)
class OfficialEncoder:
    """One released GP² encoder: the timm network, its taps and the levels' channels.

    ``fast_graph = "frozen"``: the inference fast path runs the model as a frozen TorchScript
    graph (:class:`gp2.models.inference.FrozenGraph`), set where measured faster at equal outputs
    (docs/results/latency.json, ``fast`` vs ``fast_alt``): Lite0 yes; B5 no (no faster frozen,
    and slower to build); the other presets are not measured.
    """

    timm_name: str
    taps: tuple[Tap, ...]
    channels: tuple[int, ...]
    fast_graph: str | None = None


OFFICIAL_ENCODERS = {
    "mn_lrn": OfficialEncoder("mobilenetv2_100", (0, 1, 2, 4, 6), (16, 24, 32, 96, 320)),
    "lite0_lrn": OfficialEncoder(
        "tf_efficientnet_lite0", LITE0_TAPS, tuple(LITE0_CHANNELS), fast_graph="frozen"
    ),
    "b0_lrn": OfficialEncoder(
        "tf_efficientnet_b0", (STEM, 1, 2, (4, 0), 6), (32, 24, 40, 112, 320)
    ),
    "b1_lrn": OfficialEncoder("tf_efficientnet_b1", B5_TAPS, (32, 24, 40, 112, 320)),
    "b2_lrn": OfficialEncoder("tf_efficientnet_b2", B5_TAPS, (32, 24, 48, 120, 352)),
    "b3_lrn": OfficialEncoder("tf_efficientnet_b3", B5_TAPS, (40, 32, 48, 136, 384)),
    "b4_lrn": OfficialEncoder("tf_efficientnet_b4", B5_TAPS, (48, 32, 56, 160, 448)),
    "b5_lrn": OfficialEncoder("tf_efficientnet_b5", B5_TAPS, tuple(B5_CHANNELS)),
}


def build_model(name: str, pretrained: str | None = None, **kw: Any) -> nn.Module:
    """Build the registered model ``name``.

    Args:
        name: a registered preset (see :func:`model_names`); a miss lists the known names.
        pretrained: the encoder's initial weights, a choice of :mod:`gp2.models.pretrained`:
            None / ``"none"`` (random init), ``"imagenet"``, ``"timm:<name>.<tag>"`` or a local
            file. Not stored in ``config``: checkpoints carry all weights.
        **kw: preset options; stored in ``config``, so they must be plain Python values.

    The model comes in the layout it infers fastest in
    (:func:`gp2.models.inference.inference_layout`: channels_last except LeReS), and so does
    every model :func:`gp2.models.load_model` rebuilds; the trainer sets the training layout
    (``ModelConfig.channels_last``) itself after building. Its ``pretrained_info`` is
    ``{"source": ..., "sha256": ...}`` of the loaded weights file, or None for random init.
    """
    model = MODELS.get(name)(pretrained=pretrained, **kw)
    model.config = {"name": name, **kw}
    model.pretrained_info = _loaded_weights(model)
    # Built for inference unless told otherwise: the trainer sets its own layout afterwards.
    return use_inference_layout(model)


def _loaded_weights(model: nn.Module) -> dict[str, str] | None:
    """The ``pretrained_info`` an encoder inside ``model`` recorded (one per model)."""
    infos = [m.pretrained_info for m in model.modules() if getattr(m, "pretrained_info", None)]
    return infos[0] if infos else None


# Registered models that do not map an image to log-depth, each with what it maps: the image
# contracts (and :func:`depth_model_names`) leave them out.
NOT_IMAGE_MODELS = {
    "pcm": "normalised depth and a focal length (px) to (focal_scale, shift): gp2.models.pcm",
}


def model_names() -> list[str]:
    """Every registered model name, sorted."""
    return MODELS.names()


def depth_model_names() -> list[str]:
    """The models that map an image ``[B,3,H,W]`` to log-depth, sorted: every name of
    :func:`model_names` but :data:`NOT_IMAGE_MODELS`."""
    return [name for name in MODELS.names() if name not in NOT_IMAGE_MODELS]


def _create_lrn(
    backbone: nn.Module, num_stages: int = 4, expect_channels: Sequence[int] | None = None
) -> DepthModel:
    """The one LRN builder: an encoder exposing ``channels`` + the GP² decoder sized from them."""
    if expect_channels is not None and list(backbone.channels) != list(expect_channels):
        raise AssertionError(f"encoder levels {backbone.channels} != official {expect_channels}")
    return DepthModel(backbone, LRNDecoder(backbone.channels, num_stages))


def official_lrn(name: str, pretrained: str | None = None, num_stages: int = 4) -> DepthModel:
    """A released GP² model ``name`` (a key of :data:`OFFICIAL_ENCODERS`): its encoder with the
    official taps + the LRN decoder; parameters as the official README (M): mn 2.4, lite0 3.6,
    b0 4.2, b1 6.7, b2 8, b3 11, b4 18, b5 29. ``pretrained``: the encoder's initial weights
    (``imagenet``: those the official model started from, see
    :data:`gp2.models.pretrained.IMAGENET_WEIGHTS`)."""
    spec = OFFICIAL_ENCODERS[name]
    encoder = TimmTaps(spec.timm_name, spec.taps, pretrained)
    model = _create_lrn(encoder, num_stages, spec.channels)
    if spec.fast_graph is not None:
        model.fast_graph = spec.fast_graph
    return model


for _name in OFFICIAL_ENCODERS:
    MODELS.register(_name)(partial(official_lrn, _name))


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
    room geometry fastest per CPU-second at 32x32 (gp2/models/unet.py says why)."""
    _no_weights("unet_small", pretrained)
    widths = (16, 32, 48, 64, 96, 128)
    return DepthModel(UNetEncoder(widths, depth=2), UNetDecoder(widths, depth=1))


def _no_weights(name: str, pretrained: str | None) -> None:
    if wants_weights(pretrained):
        raise ConfigError(
            f"{KEY}={str(pretrained)[:120]}: {name} has no pretrained encoder (a gp2 network "
            f"trained from scratch); set {KEY}={NONE}"
        )
