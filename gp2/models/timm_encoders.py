"""Any timm network as a depth encoder (docs/design.md §5): CNN feature levels and ViT blocks.

- :class:`TimmFeatures`: a timm CNN built with ``features_only``; its levels are timm's
  ``feature_info`` (4 or 5 maps, finest first, at whatever strides the network has, e.g.
  ConvNeXt 4..32, ResNet / RegNet / EfficientNetV2 2..32).
- :class:`ViTBlocks`: a timm ViT (DINOv2 included) read through ``forward_intermediates``: the
  tokens after 4 of its blocks, as ``[B, D, H/p, W/p]`` maps (prefix tokens dropped, the final
  norm applied); blocks after the last one read, and the classifier, are pruned.

Both take ``pretrained`` (a choice of :mod:`gp2.models.pretrained`) and record
``pretrained_info``; ``channels`` and ``reductions`` describe their maps. Images reach them
normalised as their weights expect (:func:`input_normalization`).
"""

from __future__ import annotations

import difflib
from collections.abc import Sequence

import timm
from torch import Tensor, nn

from gp2.errors import ConfigError
from gp2.models.lrn import IMAGENET_MEAN, IMAGENET_STD
from gp2.models.pretrained import (
    IMAGENET_WEIGHTS,
    KEY,
    asked_timm_weights,
    create_timm_model,
)

VIT_LEVELS = 4


class TimmFeatures(nn.Module):
    """A timm CNN's ``features_only`` levels, finest first; ``out_indices`` picks others than
    timm's default (all of them)."""

    def __init__(
        self,
        timm_name: str,
        pretrained: str | None = None,
        out_indices: Sequence[int] | None = None,
    ):
        super().__init__()
        check_timm_name(timm_name)
        options = {"out_indices": tuple(out_indices)} if out_indices is not None else {}
        not_a_cnn = (
            f"model.options.encoder={timm_name}: timm builds no features_only levels for it; "
            f"use a CNN (resnet*, convnext_*, regnet*, efficientnet*), or timm_dpt for a ViT"
        )
        self.trunk, self.pretrained_info = _create(
            timm_name, pretrained, not_a_cnn, features_only=True, **options
        )
        self.timm_name = timm_name
        self.channels = list(self.trunk.feature_info.channels())
        self.reductions = list(self.trunk.feature_info.reduction())
        if len(self.channels) not in (4, 5):
            raise ConfigError(
                f"model.options.encoder={timm_name}: the LRN decoder takes 4 or 5 levels, "
                f"timm gives {len(self.channels)} (strides {self.reductions}); pick them with "
                f"model.options.out_indices"
            )

    def forward(self, image: Tensor) -> list[Tensor]:
        return self.trunk(image)


class ViTBlocks(nn.Module):
    """A timm ViT's tokens after blocks ``indices`` (default: the last of each quarter, e.g.
    2, 5, 8, 11 of 12), as maps ``[B, D, H/p, W/p]`` with ``p`` the patch size.

    Any input whose sides are multiples of ``p`` works: the position embedding is resampled to
    the token grid (timm's ``dynamic_img_size``).
    """

    def __init__(
        self,
        timm_name: str,
        pretrained: str | None = None,
        indices: Sequence[int] | None = None,
    ):
        super().__init__()
        check_timm_name(timm_name)
        not_a_vit = (
            f"model.options.encoder={timm_name} is no timm ViT with forward_intermediates; use "
            f"a vit_* / deit_* / eva* name, or timm_lrn for a CNN"
        )
        trunk, self.pretrained_info = _create(
            timm_name, pretrained, not_a_vit, dynamic_img_size=True
        )
        if not hasattr(trunk, "forward_intermediates") or not hasattr(trunk, "patch_embed"):
            raise ConfigError(not_a_vit)
        depth = len(trunk.blocks)
        default = [depth * (i + 1) // VIT_LEVELS - 1 for i in range(VIT_LEVELS)]
        self.indices = list(indices) if indices is not None else default
        if len(self.indices) != VIT_LEVELS or not all(0 <= i < depth for i in self.indices):
            raise ConfigError(
                f"model.options.indices={self.indices}: give {VIT_LEVELS} block indices below "
                f"{depth} ({timm_name} has {depth} blocks)"
            )
        trunk.prune_intermediate_layers(self.indices, prune_norm=False, prune_head=True)
        self.trunk = trunk
        self.timm_name = timm_name
        height, width = trunk.patch_embed.patch_size
        if height != width:
            raise ConfigError(f"model.options.encoder={timm_name}: patches must be square")
        self.patch_size = height
        self.channels = [trunk.embed_dim] * VIT_LEVELS
        self.reductions = [height] * VIT_LEVELS

    @property
    def export_size(self) -> tuple[int, int]:
        """The one input ``(H, W)`` an ONNX export can trace: the position embedding's own
        grid (for any other size timm resamples it with an antialiased bicubic that the
        exporter has no op for)."""
        rows, cols = self.trunk.patch_embed.grid_size
        return rows * self.patch_size, cols * self.patch_size

    def forward(self, image: Tensor) -> list[Tensor]:
        return self.trunk.forward_intermediates(
            image, indices=self.indices, norm=True, intermediates_only=True
        )


def check_timm_name(timm_name: str) -> None:
    """A :class:`ConfigError` (with the closest names) unless timm knows ``timm_name``."""
    if not isinstance(timm_name, str) or not timm.is_model(timm_name) or "." in timm_name:
        known = timm.list_models()
        close = difflib.get_close_matches(str(timm_name), known, n=3)
        hint = f" Did you mean {', '.join(close)}?" if close else ""
        raise ConfigError(
            f"model.options.encoder={str(timm_name)[:80]}: not a timm model name (no tag: the "
            f"weights go in {KEY}).{hint} timm.list_models() lists them"
        )


def input_normalization(
    timm_name: str, pretrained: str | None = None
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``(mean, std)`` the encoder's initial weights expect: those of the timm weights
    ``pretrained`` names (``imagenet``, ``timm:<name>.<tag>``), else (random init, a local file)
    those of the architecture's recorded weights (its
    :data:`~gp2.models.pretrained.IMAGENET_WEIGHTS` entry, else timm's default tag).

    The models keep them in their state dict, so a checkpoint restores the normalisation its
    weights were trained with.
    """
    recorded = IMAGENET_WEIGHTS.get(timm_name, timm_name)
    try:
        cfg = timm.models.get_pretrained_cfg(asked_timm_weights(pretrained, timm_name) or recorded)
    except RuntimeError:  # an unknown tag: refused, with the known ones, when the weights load
        cfg = timm.models.get_pretrained_cfg(recorded)
    return _mean_std(cfg)


def _mean_std(cfg) -> tuple[tuple[float, ...], tuple[float, ...]]:
    if cfg is None:  # an architecture timm has no weights for: ImageNet's statistics
        return IMAGENET_MEAN, IMAGENET_STD
    return tuple(cfg.mean), tuple(cfg.std)


def _create(
    timm_name: str, pretrained: str | None, refusal: str, **timm_kwargs
) -> tuple[nn.Module, dict | None]:
    """:func:`create_timm_model`, with ``refusal`` when the architecture refuses
    ``timm_kwargs``."""
    try:
        return create_timm_model(timm_name, pretrained, **timm_kwargs)
    except (TypeError, RuntimeError) as err:
        raise ConfigError(f"{refusal} ({str(err)[:120]})") from None
