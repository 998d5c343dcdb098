"""A small U-Net that learns room geometry per CPU-second at 32-64 px (docs/design.md §5).

Shapes: image ``[B,3,H,W]`` RGB in [0,1] (H, W multiples of 32, as every gp2 model) ->
``log_depth [B,1,H,W]``. Levels ``i = 0..L-1`` sit at stride ``2**i`` with ``widths[i]`` channels.

Why this shape and not the LRN decoder of the GP² models:
- the LRN decoder is linear (no nonlinearity between its 1x1 convs) and predicts at stride 2;
  at 64 px with random init that caps what it learns in CPU minutes. Here every decoder conv is
  3x3 conv -> BN -> ReLU, so the decoder can shape geometry, not only re-weight encoder maps;
- a full-resolution level (stride 1) with its own skip: room edges and object boundaries are a
  pixel or two wide at 64 px, and a stride-2 head blurs exactly those;
- the coarsest level sits at stride 32 (2x2 cells at 64 px): the disparity shift that L_UTS
  teaches is a property of the whole room, so some features must see the whole image;
- plain conv-BN-ReLU with narrow widths: on one CPU core a 3x3 conv at 16-64 channels is the
  cheapest op per useful FLOP; no attention, pooling pyramids or depthwise convs (slow on CPU).
- skips are concatenated, not added: the decoder chooses how much fine detail to keep;
- NHWC activations (``model.channels_last``, which the training config turns on): 10 % faster
  per training step on one CPU core at 32-64 px (measured; docs/results/frontier.json).
Measured on one core (docs/results/frontier.json): at equal CPU time, 32x32 inputs learn room
geometry better than 64x64 (more steps beat more pixels), and so the coarsest level is 1x1 there.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gp2.models.backbones import ConvBNAct, LevelEncoder


class UNetEncoder(LevelEncoder):
    """Level 0: ``ConvBNAct`` at full resolution; level i > 0: a stride-2 ``ConvBNAct`` then
    ``depth - 1`` stride-1 ones; ``forward`` (``LevelEncoder``'s) returns every level's map."""

    def __init__(self, widths: Sequence[int], depth: int = 2):
        super().__init__()
        if len(widths) < 2 or depth < 1:
            raise ValueError(f"need >= 2 widths and depth >= 1, got {list(widths)}, {depth}")
        self.levels = nn.ModuleList()
        in_channels = 3
        for index, width in enumerate(widths):
            blocks = [ConvBNAct(in_channels, width, stride=1 if index == 0 else 2)]
            blocks += [ConvBNAct(width, width) for _ in range(depth - 1)]
            self.levels.append(nn.Sequential(*blocks))
            in_channels = width
        self.channels = list(widths)
        self.reductions = [2**i for i in range(len(widths))]


class UNetDecoder(nn.Module):
    """Top-down: ``x = f_{L-1}``; for each finer level ``x = fuse_i(cat(up2(x), f_i))`` with
    ``fuse_i`` = ``depth`` x ``ConvBNAct`` to ``channels[i]``; ``head``: 1x1 conv to log-depth."""

    def __init__(self, channels: Sequence[int], depth: int = 1):
        super().__init__()
        self.channels = list(channels)
        self.fuse = nn.ModuleList()
        for fine, coarse in zip(self.channels, self.channels[1:]):
            blocks = [ConvBNAct(fine + coarse, fine)]
            blocks += [ConvBNAct(fine, fine) for _ in range(depth - 1)]
            self.fuse.append(nn.Sequential(*blocks))
        self.head = nn.Conv2d(self.channels[0], 1, 1)

    def forward(self, features: Sequence[Tensor]) -> Tensor:
        if len(features) != len(self.channels):
            raise ValueError(f"expected {len(self.channels)} feature maps, got {len(features)}")
        x = features[-1]
        for level in range(len(features) - 2, -1, -1):
            up = F.interpolate(x, size=features[level].shape[-2:], mode="bilinear")
            x = self.fuse[level](torch.cat([up, features[level]], dim=1))
        return self.head(x)
