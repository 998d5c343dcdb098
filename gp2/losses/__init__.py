"""Public loss API of gp2: GP²'s L_UTS / L_UTSS mixture and the baselines' losses.

Every loss takes ``[B,1,H,W]`` maps and a bool ``mask`` (True = valid), works per image over
valid pixels only, in float32 even under autocast, and returns a per-image ``Tensor[B]``;
:func:`reduce_batch` averages it over images with enough valid pixels. Invalid pixels may hold
anything (0, inf, NaN). Spaces: ``log_depth`` is the natural log of depth, ``disparity = 1/depth``.

Use the GP² loss in your own model (runs as is)::

    import torch
    from gp2.losses import build_loss, gp2_loss, reduce_batch

    model = torch.nn.Conv2d(3, 1, 3, padding=1)        # any net whose output is log-depth
    image = torch.rand(4, 3, 64, 64)
    target = torch.rand(4, 1, 64, 64) + 0.5            # depth on UTS rows, disparity elsewhere
    mask = target > 0.6                                # bool [B,1,H,W], True = valid pixel
    is_uts = torch.tensor([True, True, False, False])  # UTS/metric rows vs UTSS (stereo) rows
    per_image = gp2_loss(model(image), target, mask, is_uts)   # [B]
    loss = reduce_batch(per_image, mask)               # mean over images with >= 10 valid px
    loss.backward()

By name, with each term for logging (``loss_names()`` lists them); the built loss owns its
``min_valid`` and reduces with it::

    loss_fn = build_loss("gp2", min_valid=10)
    per_image, terms = loss_fn(model(image), target, mask, is_uts)  # {"uts": [B], "utss": [B]}
    loss = loss_fn.reduce(per_image, mask)             # = reduce_batch(per_image, mask, 10)
"""

from __future__ import annotations

from typing import Any

from gp2.losses.core import gp2_loss, reduce_batch, uts_loss, utss_loss
from gp2.losses.gradient import megadepth_gradient_loss, multiscale_gradient
from gp2.losses.leres import edge_ranking_loss, ilnr_loss, msgil_loss
from gp2.losses.midas import midas_gradient_loss, midas_loss, midas_ssi_loss
from gp2.losses.pcm import pcm_loss, pcm_loss_terms
from gp2.losses.registered import Loss
from gp2.losses.silog import silog_loss
from gp2.registry import LOSSES


def build_loss(name: str, **kwargs: Any) -> Loss:
    """The registered loss ``name`` built with ``kwargs``; a miss lists the known names.

    The result is called as ``loss(log_depth, target, mask, is_uts, image=None)`` and returns
    ``(per_image_total [B], {term_name: [B]})``; ``loss.reduce(per_image, mask)`` is the batch
    mean over images with at least ``loss.min_valid`` valid pixels (every loss takes
    ``min_valid``, default 10).
    """
    return LOSSES.build(name, **kwargs)


# Registered losses that do not take log-depth maps, each with its inputs: the depth losses'
# contracts (and :func:`depth_loss_names`) leave them out.
NOT_DEPTH_LOSSES = {
    "pcm": "a PCM's predicted (focal_scale, shift) against a training pair's, {name: [B]} dicts",
}


def loss_names() -> list[str]:
    """Names accepted by :func:`build_loss`, sorted."""
    return LOSSES.names()


def depth_loss_names() -> list[str]:
    """The losses on ``(log_depth, target, mask, is_uts)`` maps, sorted: every name of
    :func:`loss_names` but :data:`NOT_DEPTH_LOSSES`."""
    return [name for name in LOSSES.names() if name not in NOT_DEPTH_LOSSES]


__all__ = [
    "Loss",
    "NOT_DEPTH_LOSSES",
    "build_loss",
    "depth_loss_names",
    "edge_ranking_loss",
    "gp2_loss",
    "ilnr_loss",
    "loss_names",
    "megadepth_gradient_loss",
    "midas_gradient_loss",
    "midas_loss",
    "midas_ssi_loss",
    "msgil_loss",
    "multiscale_gradient",
    "pcm_loss",
    "pcm_loss_terms",
    "reduce_batch",
    "silog_loss",
    "uts_loss",
    "utss_loss",
]
