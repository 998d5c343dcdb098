"""GP²'s LRN decoder under any timm CNN encoder (docs/design.md §5).

The decoder is the paper's, :class:`gp2.models.lrn.LRNDecoder`, with its channel-adaptive
fusion: each level is refined at its own encoder width (``fuse_i`` maps level ``i+1`` to level
``i``'s width). The levels are the encoder's timm ``feature_info`` (4 or 5 maps, finest first,
at whatever strides it has); the decoder upsamples by each stride ratio and the head by the
finest level's stride, and the model's ``input_multiple`` is the coarsest stride (32).

``build_model("timm_lrn", encoder="resnet18")`` puts any timm CNN that supports
``features_only`` under the decoder; the presets below name four. ``imagenet`` weights: the
:data:`gp2.models.pretrained.IMAGENET_WEIGHTS` entry of the architecture (ImageNet-1k only,
as the paper's encoders), else timm's default ImageNet-1k tag.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from gp2.errors import ConfigError
from gp2.models.lrn import DepthModel, LRNDecoder
from gp2.models.timm_encoders import TimmFeatures, input_normalization
from gp2.registry import MODELS


@dataclass(frozen=True)
class TimmPreset:
    """A named timm encoder and the model's parameter count (millions, 0.1 M precision)."""

    encoder: str
    params_m: float


TIMM_LRN_PRESETS = {
    "convnext_tiny_lrn": TimmPreset("convnext_tiny", 32.1),  # levels /4../32: 96 ... 768
    "resnet50_lrn": TimmPreset("resnet50", 54.2),  # 64 ... 2048: the /32 CRP alone is 21 M
    "regnetx_lrn": TimmPreset("regnetx_032", 21.1),  # RegNetX-3.2GF, 32 ... 1008
    "efficientnetv2_s_lrn": TimmPreset("tf_efficientnetv2_s", 20.4),  # 24 ... 256
}


@MODELS.register("timm_lrn")
def timm_lrn(
    pretrained: str | None = None,
    encoder: str | None = None,
    num_stages: int = 4,
    out_indices: Sequence[int] | None = None,
) -> DepthModel:
    """The LRN decoder under the timm CNN ``encoder`` (a ``timm.list_models()`` name).

    Args:
        pretrained: the encoder's initial weights (:mod:`gp2.models.pretrained`).
        encoder: the timm architecture, without a weights tag.
        num_stages: pooling stages per CRP block (4 in GP²).
        out_indices: timm ``features_only`` levels to take (default: all, which must be 4 or 5).
    """
    if encoder is None:
        raise ConfigError(
            "timm_lrn needs model.options.encoder, a timm CNN name (e.g. resnet18); or use a "
            f"preset: {', '.join(TIMM_LRN_PRESETS)}"
        )
    mean, std = input_normalization(encoder, pretrained)
    features = TimmFeatures(encoder, pretrained, out_indices)
    decoder = LRNDecoder(features.channels, num_stages, features.reductions)
    multiple = features.reductions[-1]
    return DepthModel(
        features, decoder, input_multiple=multiple, mean=mean, std=std, normalization_in_state=True
    )


def _preset(encoder: str):
    def build(pretrained: str | None = None, num_stages: int = 4) -> DepthModel:
        return timm_lrn(pretrained, encoder=encoder, num_stages=num_stages)

    build.__doc__ = f"The LRN decoder under timm ``{encoder}`` (see :func:`timm_lrn`)."
    return build


for _name, _preset_spec in TIMM_LRN_PRESETS.items():
    MODELS.register(_name)(_preset(_preset_spec.encoder))
