"""The GP² Light-Weight RefineNet decoder and the depth model wrapper (docs/design.md §5).

Shapes: ``B`` batch, ``C_i`` channels of level i (GP²: i = 1..5 at strides 2..32), ``H, W``
input size (multiples of the model's ``input_multiple``, 32 here). The decoder maps the encoder
maps to ``log_depth [B,1,H,W]``.

GP²'s decoder differs from the original LRN: a BN "adapt" 1x1 conv opens each CRP block, every
stage conv has BN, the block returns the *mean* of its ``num_stages + 1`` summands, there is no
nonlinearity at all, every fusion conv maps level i+1 to level i's *own* width, and the head is a
1x1 conv at stride 2 followed by a fixed x2 bilinear upsample.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
# The total stride of the GP² encoders: their inputs are multiples of it (docs/design.md §5).
DEFAULT_INPUT_MULTIPLE = 32


class ConvBN(nn.Sequential):
    """1x1 conv without bias, then BN (``.0`` conv, ``.1`` BN)."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__(
            nn.Conv2d(in_channels, out_channels, 1, bias=False), nn.BatchNorm2d(out_channels)
        )


class CRPBlock(nn.Module):
    """Chained residual pooling, GP² variant: ``x = ConvBN(x)``; ``t = x``; repeat ``num_stages``
    times ``t = ConvBN(maxpool5x5_s1(t))``, ``x = x + t``; return ``x / (num_stages + 1)``."""

    def __init__(self, channels: int, num_stages: int = 4):
        super().__init__()
        self.adapt = ConvBN(channels, channels)
        self.stages = nn.ModuleList(ConvBN(channels, channels) for _ in range(num_stages))

    def forward(self, x: Tensor) -> Tensor:
        x = self.adapt(x)
        top = x
        for stage in self.stages:
            top = stage(max_pool5(top))
            x = x + top
        return x / (len(self.stages) + 1)


class LRNDecoder(nn.Module):
    """Top-down refinement over the encoder's levels, finest first in ``channels``.

    ``r_n = CRP_n(f_n)``; ``r_i = CRP_i(up(fuse_i(r_{i+1})) + f_i)`` with ``fuse_i`` a 1x1 conv
    (with bias) from ``C_{i+1}`` to ``C_i`` and ``up`` bilinear by the stride ratio of the two
    levels; ``head`` is a 1x1 conv ``C_1 -> 1``, then bilinear up by the finest level's stride.
    ``reductions`` are the levels' strides, by default GP²'s five at 2, 4, ..., 32 (every ``up``
    then x2). Module index ``i`` in ``crp``/``fuse`` is level ``i + 1``.
    """

    def __init__(
        self,
        channels: Sequence[int],
        num_stages: int = 4,
        reductions: Sequence[int] | None = None,
    ):
        super().__init__()
        self.channels = list(channels)
        self.reductions = list(reductions or [2**i for i in range(1, len(self.channels) + 1)])
        self.factors = _stride_ratios(self.reductions, len(self.channels))
        self.crp = nn.ModuleList(CRPBlock(c, num_stages) for c in self.channels)
        self.fuse = nn.ModuleList(
            nn.Conv2d(coarse, fine, 1) for fine, coarse in zip(self.channels, self.channels[1:])
        )
        self.head = nn.Conv2d(self.channels[0], 1, 1)

    def forward(self, features: Sequence[Tensor]) -> Tensor:
        if len(features) != len(self.crp):
            raise ValueError(f"expected {len(self.crp)} feature maps, got {len(features)}")
        x = self.crp[-1](features[-1])
        for level in range(len(features) - 2, -1, -1):
            x = _upsample(self.fuse[level](x), self.factors[level + 1]) + features[level]
            x = self.crp[level](x)
        return _upsample(self.head(x), self.factors[0])


def _stride_ratios(reductions: Sequence[int], num_levels: int) -> list[int]:
    """``[r_1, r_2 / r_1, ..., r_n / r_{n-1}]``: each an integer >= 1, else a ``ValueError``."""
    if len(reductions) != num_levels:
        raise ValueError(f"{num_levels} levels need {num_levels} strides, got {list(reductions)}")
    ratios = [reductions[0]] + [b / a for a, b in zip(reductions, reductions[1:])]
    if any(r < 1 or r != int(r) for r in ratios):
        raise ValueError(f"level strides {list(reductions)} must grow by integer factors")
    return [int(r) for r in ratios]


def max_pool5(x: Tensor) -> Tensor:
    """5x5 max-pool, stride 1, padding 2, as a 1x5 then a 5x1 pool: the same values (a max
    over a box is a max of row maxima) at 10 instead of 25 comparisons per pixel."""
    x = F.max_pool2d(x, kernel_size=(1, 5), stride=1, padding=(0, 2))
    return F.max_pool2d(x, kernel_size=(5, 1), stride=1, padding=(2, 0))


def _upsample(x: Tensor, factor: int) -> Tensor:
    if factor == 1:
        return x
    return F.interpolate(x, scale_factor=float(factor), mode="bilinear", align_corners=False)


class DepthModel(nn.Module):
    """Mean/std normalisation -> encoder -> decoder; predicts log-depth (up to a shift).

    ``forward(image)``: image ``[B,3,H,W]`` RGB in [0,1], H and W multiples of
    ``input_multiple`` -> ``log_depth [B,1,H,W]``. ``config`` is the dict
    ``build_model(**config)`` rebuilds it from (attached by :func:`gp2.models.build_model`).

    ``input_multiple`` is the stride the network needs its input sides to be multiples of, the
    number the size rule (``gp2.models.inference.network_input_size``'s ``multiple``, see
    :func:`input_multiple`) reads: 32 for the GP² encoders, the patch size of a ViT (14 for
    DINOv2). ``mean``/``std``: the normalisation its encoder expects, ImageNet's by default (the
    official GP² code uses it for every encoder, Lite0 included); ``normalization_in_state``
    keeps them in the state dict, where they depend on the weights the encoder started from.

    ``channels_last`` (a runtime switch, not part of the config) runs the network on NHWC
    activations: on CPU the 5x5 max-pools of the CRP blocks are ~3x faster that way, which makes a
    training step ~3x faster. Weights and the returned map keep the default layout. The model
    has no opinion of its own: it starts off (NCHW) and whoever runs it sets the switch, the
    trainer from ``ModelConfig.channels_last``, the one owner of that default (§7). NHWC and NCHW
    give the same values up to float rounding (~1e-6 in log-depth), not bit for bit.
    """

    output_space = "log_depth"

    def __init__(
        self,
        backbone: nn.Module,
        decoder: nn.Module,
        channels_last: bool = False,
        input_multiple: int = DEFAULT_INPUT_MULTIPLE,
        mean: Sequence[float] = IMAGENET_MEAN,
        std: Sequence[float] = IMAGENET_STD,
        normalization_in_state: bool = False,
    ):
        super().__init__()
        self.backbone = backbone
        self.decoder = decoder
        self.channels_last = channels_last
        self.input_multiple = input_multiple
        self.config: dict[str, Any] = {}
        # Constants of the encoder, kept out of the state dict so checkpoints hold learnt weights
        # only, unless the normalisation follows the weights it started from (timm models).
        persistent = normalization_in_state
        self.register_buffer("mean", torch.tensor(mean).view(1, 3, 1, 1), persistent=persistent)
        self.register_buffer("std", torch.tensor(std).view(1, 3, 1, 1), persistent=persistent)

    def forward(self, image: Tensor) -> Tensor:
        check_image(image, self.input_multiple)
        x = (image - self.mean) / self.std
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        return self.decoder(self.backbone(x)).contiguous()


def input_multiple(model: nn.Module) -> int:
    """The stride a model's input sides must be multiples of (``input_multiple``; 32 for a
    model that does not declare one)."""
    return int(getattr(model, "input_multiple", DEFAULT_INPUT_MULTIPLE))


def check_image(image: Tensor, multiple: int = DEFAULT_INPUT_MULTIPLE) -> None:
    if image.ndim != 4 or image.shape[1] != 3:
        raise ValueError(f"image must be [B,3,H,W] RGB in [0,1], got {tuple(image.shape)}")
    height, width = image.shape[-2:]
    exporting = torch.jit.is_tracing() or torch.compiler.is_compiling()
    if not exporting and (height % multiple or width % multiple):
        raise ValueError(
            f"image size {height}x{width} is not a multiple of {multiple}; resize or pad it, "
            f"or use gp2.models.predict(..., multiple={multiple}), which handles any size"
        )
