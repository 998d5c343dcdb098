"""ViT encoders with a DPT-style head (Ranftl et al., ICCV 2021), docs/design.md §5.

Shapes: image ``[B,3,H,W]``, H and W multiples of the patch size ``p`` (14 for DINOv2, the
model's ``input_multiple``); ``h, w = H/p, W/p`` is the token grid.

- Encoder (:class:`gp2.models.timm_encoders.ViTBlocks`): the tokens after 4 blocks of a timm
  ViT, each ``[B, D, h, w]`` (readout token ignored, final norm applied).
- Reassemble: per level a 1x1 conv ``D -> widths[i]``, then to 4 scales: a 4x4 and a 2x2
  stride-4/2 transposed conv (grids ``4h``, ``2h``), the grid itself (``h``), a 3x3 stride-2
  conv (``ceil(h/2)``); then a 3x3 conv to ``features`` channels.
- Fusion, coarse to fine: ``x = RCU(x + RCU(skip))`` (the coarsest without a skip), resized
  bilinearly to the next finer level's grid (the finest: x2), then a 1x1 conv. ``RCU(x) = x +
  conv3x3(relu(conv3x3(relu(x))))``.
- Head: 3x3 conv to ``features / 2``, bilinear resize to ``H x W``, 3x3 conv to 32, ReLU, 1x1
  conv to one channel: log-depth (no final activation; a log-depth has any sign).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch.nn.functional as F
from torch import Tensor, nn

from gp2.errors import ConfigError
from gp2.models.lrn import DepthModel
from gp2.models.timm_encoders import VIT_LEVELS, ViTBlocks, input_normalization
from gp2.registry import MODELS

HEAD_CHANNELS = 32


class ResidualConvUnit(nn.Module):
    """``x + conv3x3(relu(conv3x3(relu(x))))``, width kept."""

    def __init__(self, channels: int):
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1)

    def forward(self, x: Tensor) -> Tensor:
        return x + self.conv2(F.relu(self.conv1(F.relu(x))))


class FusionBlock(nn.Module):
    """``out(resize(RCU_2(x + RCU_1(skip)), size))``; the coarsest level's block has no skip:
    ``out(resize(RCU_2(x), size))``."""

    def __init__(self, channels: int, with_skip: bool = True):
        super().__init__()
        self.skip_unit = ResidualConvUnit(channels) if with_skip else None
        self.unit = ResidualConvUnit(channels)
        self.out = nn.Conv2d(channels, channels, 1)

    def forward(self, x: Tensor, skip: Tensor | None, size: Sequence[int]) -> Tensor:
        if self.skip_unit is not None:
            x = x + self.skip_unit(skip)
        return self.out(_resize(self.unit(x), size))


def _resample(width: int, level: int) -> nn.Module:
    """Level 0..3 of the token grid to grids 4h, 2h, h, ceil(h/2)."""
    if level == 0:
        return nn.ConvTranspose2d(width, width, 4, stride=4)
    if level == 1:
        return nn.ConvTranspose2d(width, width, 2, stride=2)
    if level == 2:
        return nn.Identity()
    return nn.Conv2d(width, width, 3, stride=2, padding=1)


class DPTHead(nn.Module):
    """Four token maps ``[B, D_i, h, w]`` -> ``log_depth [B,1,h*p,w*p]`` (see the module doc)."""

    def __init__(
        self, channels: Sequence[int], patch_size: int, widths: Sequence[int], features: int
    ):
        super().__init__()
        if len(channels) != VIT_LEVELS or len(widths) != VIT_LEVELS:
            raise ValueError(f"DPT takes {VIT_LEVELS} levels, got {channels} and {widths}")
        self.patch_size = patch_size
        self.reassemble = nn.ModuleList(
            nn.Sequential(nn.Conv2d(c, w, 1), _resample(w, i))
            for i, (c, w) in enumerate(zip(channels, widths))
        )
        self.project = nn.ModuleList(
            nn.Conv2d(w, features, 3, padding=1, bias=False) for w in widths
        )
        self.fusion = nn.ModuleList(
            FusionBlock(features, with_skip=level < VIT_LEVELS - 1) for level in range(VIT_LEVELS)
        )
        self.head_in = nn.Conv2d(features, features // 2, 3, padding=1)
        self.head = nn.Sequential(
            nn.Conv2d(features // 2, HEAD_CHANNELS, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(HEAD_CHANNELS, 1, 1),
        )

    def forward(self, tokens: Sequence[Tensor]) -> Tensor:
        if len(tokens) != VIT_LEVELS:
            raise ValueError(f"expected {VIT_LEVELS} token maps, got {len(tokens)}")
        maps = [proj(re(t)) for t, re, proj in zip(tokens, self.reassemble, self.project)]
        # Fusion L resizes to level L-1's grid; the finest (L = 0) to twice its own.
        finest = maps[0].shape[-2:]
        out_sizes = [(2 * finest[0], 2 * finest[1])] + [m.shape[-2:] for m in maps[:-1]]
        x = self.fusion[-1](maps[-1], None, out_sizes[-1])
        for level in range(VIT_LEVELS - 2, -1, -1):
            x = self.fusion[level](x, maps[level], out_sizes[level])
        grid = tokens[0].shape[-2:]
        size = (grid[0] * self.patch_size, grid[1] * self.patch_size)
        return self.head(_resize(self.head_in(x), size))


def _resize(x: Tensor, size: Sequence[int]) -> Tensor:
    return F.interpolate(x, size=tuple(size), mode="bilinear", align_corners=False)


@dataclass(frozen=True)
class ViTPreset:
    """A named timm ViT, the head's widths, and the parameter count (millions, 0.1 M)."""

    encoder: str
    widths: tuple[int, ...]
    features: int
    params_m: float


# Widths and fusion features as Depth Anything's DPT heads on DINOv2 ViT-S / ViT-B.
DPT_PRESETS = {
    "dinov2_small_dpt": ViTPreset("vit_small_patch14_dinov2", (48, 96, 192, 384), 64, 24.7),
    "dinov2_base_dpt": ViTPreset("vit_base_patch14_dinov2", (96, 192, 384, 768), 128, 97.2),
}


@MODELS.register("timm_dpt")
def timm_dpt(
    pretrained: str | None = None,
    encoder: str | None = None,
    indices: Sequence[int] | None = None,
    widths: Sequence[int] | None = None,
    features: int | None = None,
) -> DepthModel:
    """A DPT head on the timm ViT ``encoder`` (e.g. ``vit_small_patch16_224``).

    Args:
        pretrained: the encoder's initial weights (:mod:`gp2.models.pretrained`); DINOv2's are
            ``timm:<name>.lvd142m`` (no ImageNet-1k weights: ``imagenet`` is refused).
        encoder: the timm ViT architecture, without a weights tag.
        indices: the 4 blocks read (default: the last of each quarter of the blocks).
        widths: reassemble widths (default ``D/8, D/4, D/2, D`` for embedding width ``D``).
        features: fusion width (default ``D/6`` rounded down to a multiple of 8).
    """
    if encoder is None:
        raise ConfigError(
            "timm_dpt needs model.options.encoder, a timm ViT name (e.g. vit_small_patch16_224);"
            f" or use a preset: {', '.join(DPT_PRESETS)}"
        )
    mean, std = input_normalization(encoder, pretrained)
    vit = ViTBlocks(encoder, pretrained, indices)
    dim = vit.channels[0]
    widths = list(widths) if widths is not None else [dim // 8, dim // 4, dim // 2, dim]
    features = features if features is not None else max(8, dim // 6 // 8 * 8)
    head = DPTHead(vit.channels, vit.patch_size, widths, features)
    return DepthModel(
        vit, head, input_multiple=vit.patch_size, mean=mean, std=std, normalization_in_state=True
    )


def _preset(spec: ViTPreset):
    def build(pretrained: str | None = None) -> DepthModel:
        return timm_dpt(pretrained, spec.encoder, widths=spec.widths, features=spec.features)

    build.__doc__ = f"A DPT head on timm ``{spec.encoder}`` (see :func:`timm_dpt`)."
    return build


for _name, _spec in DPT_PRESETS.items():
    MODELS.register(_name)(_preset(_spec))
