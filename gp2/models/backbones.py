"""Encoders that return the five GP² feature levels (strides 2, 4, 8, 16, 32).

Shapes: image ``[B,3,H,W]`` (already mean/std normalised), H and W multiples of 32;
``forward`` returns a list of five maps ``[B,C_i,H/r_i,W/r_i]`` with ``C_i = channels[i]`` and
``r_i = reductions[i]``.

Two kinds:
- :class:`TimmTaps`: a timm EfficientNet / MobileNetV2 run stem -> blocks by hand, tapping the
  official GP² levels (timm's ``features_only`` defaults differ: Lite0 /16 is blocks.4 there,
  blocks.3 here; B5 /2 is blocks.0 there, the stem here; B0 /16 is the first block of stage 4,
  as segmentation_models_pytorch 0.1.0 cuts it). Submodule names equal timm's (``conv_stem``,
  ``bn1``, ``blocks.*``), so timm ImageNet weights and converted official weights load by name.
  The official B0–B5 encoders (efficientnet-pytorch 0.6.3) pad every conv with TF "SAME"
  padding fixed for the variant's nominal image size (224 ... 456, all even); on inputs that
  are multiples of 32 (every stride-2 input even) that is timm's dynamic "SAME" padding.
- :class:`ConvEncoder`: a light plain-conv encoder for fast CPU experiments, no weights needed.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from gp2.models.pretrained import create_timm_model

STEM = "stem"
# A tap: the stem, a stage index (its last block's output) or (stage, block) inside a stage.
Tap = str | int | tuple[int, int]


class TimmTaps(nn.Module):
    """A timm EfficientNet trunk that returns the outputs of ``taps`` (``"stem"`` or a block index).

    Blocks after the last tap, the 1x1 ``conv_head`` and the classifier are dropped: GP² never
    uses them, and the official parameter counts exclude them. ``pretrained``: a choice of
    :mod:`gp2.models.pretrained`; ``pretrained_info`` records what was loaded.
    """

    def __init__(self, timm_name: str, taps: Sequence[Tap], pretrained: str | None = None):
        super().__init__()
        trunk, self.pretrained_info = create_timm_model(timm_name, pretrained)
        self.timm_name = timm_name
        self.taps = tuple(taps)
        last = max(t[0] if isinstance(t, tuple) else t for t in self.taps if t != STEM)
        self.conv_stem = trunk.conv_stem
        self.bn1 = trunk.bn1  # timm BatchNormAct2d: BN + the stem activation
        self.blocks = nn.Sequential(*list(trunk.blocks.children())[: last + 1])
        self.channels, self.reductions = _probe(self)

    def forward(self, image: Tensor) -> list[Tensor]:
        x = self.bn1(self.conv_stem(image))
        features = [x] if STEM in self.taps else []
        for stage_index, stage in enumerate(self.blocks):
            for block_index, block in enumerate(stage):
                x = block(x)
                if (stage_index, block_index) in self.taps:
                    features.append(x)
            if stage_index in self.taps:
                features.append(x)
        return features


class ConvBNAct(nn.Sequential):
    """3x3 conv (no bias) -> BN -> ReLU; ``stride`` 2 halves the resolution."""

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1):
        super().__init__(
            nn.Conv2d(in_channels, out_channels, 3, stride, padding=1, bias=False),
            nn.BatchNorm2d(out_channels),
            nn.ReLU(inplace=True),
        )


class ResidualBlock(nn.Module):
    """Two 3x3 ConvBN with a ReLU between and an identity shortcut (a ResNet basic block)."""

    def __init__(self, channels: int):
        super().__init__()
        self.conv1 = ConvBNAct(channels, channels)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(channels)
        self.act = nn.ReLU(inplace=True)

    def forward(self, x: Tensor) -> Tensor:
        return self.act(x + self.bn2(self.conv2(self.conv1(x))))


class LevelEncoder(nn.Module):
    """An encoder made of ``self.levels`` run in turn; ``forward`` returns every level's
    output, finest first (what the decoders take)."""

    levels: nn.ModuleList

    def forward(self, image: Tensor) -> list[Tensor]:
        features, x = [], image
        for level in self.levels:
            x = level(x)
            features.append(x)
        return features


class ConvEncoder(LevelEncoder):
    """Five stride-2 levels: ``ConvBNAct(stride 2)`` then ``depths[i]`` residual blocks each.

    Built for speed on CPU at ~128x128 (the demo and the UTS-ratio ablation), with enough
    receptive field at /32 to see the whole image.
    """

    def __init__(self, widths: Sequence[int], depths: Sequence[int]):
        super().__init__()
        if len(widths) != 5 or len(depths) != 5:
            raise ValueError(f"need 5 widths and 5 depths, got {list(widths)} and {list(depths)}")
        self.levels = nn.ModuleList()
        in_channels = 3
        for width, depth in zip(widths, depths):
            blocks = [ConvBNAct(in_channels, width, stride=2)]
            blocks += [ResidualBlock(width) for _ in range(depth)]
            self.levels.append(nn.Sequential(*blocks))
            in_channels = width
        self.channels = list(widths)
        self.reductions = [2, 4, 8, 16, 32]


@torch.no_grad()
def _probe(encoder: nn.Module, size: int = 64) -> tuple[list[int], list[int]]:
    """Channels and reductions of the tapped levels, from one eval-mode pass (no BN update)."""
    was_training = encoder.training
    encoder.eval()
    features = encoder(torch.zeros(1, 3, size, size))
    encoder.train(was_training)
    return [f.shape[1] for f in features], [size // f.shape[-1] for f in features]
