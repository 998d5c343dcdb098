"""Eigen et al. (NIPS 2014) scale-invariant log loss, SILog."""

from __future__ import annotations

import torch
from torch import Tensor

from gp2.losses.core import float32_no_autocast, mean_valid, prepare, zero_unless


@float32_no_autocast
def silog_loss(
    log_depth: Tensor,
    depth: Tensor,
    mask: Tensor,
    variance_focus: float = 1.0,
    min_valid: int = 10,
) -> Tensor:
    """``mean(g^2) - lambda * mean(g)^2`` with ``g = log_depth - log(depth)``, per image ``[B]``.

    With ``variance_focus`` (lambda) 1 this is Eigen's scale-invariant error, equal to the
    pairwise form ``(1/2n^2) sum_ij ((l_i - l_j) - (log d_i - log d_j))^2``, and invariant to
    ``depth -> s * depth``: the right choice for UTS targets. Eigen trained with lambda 0.5 on
    metric depth; pass ``variance_focus=0.5`` for that.

    Args:
        log_depth: predicted natural-log depth ``[B,1,H,W]``.
        depth: target depth ``[B,1,H,W]``; ``<= 0`` counts as invalid.
        mask: bool ``[B,1,H,W]``, True = valid.
        variance_focus: lambda in [0, 1].
        min_valid: images with fewer valid pixels give exactly 0.

    Returns:
        Per-image loss ``[B]`` in squared log-depth units.
    """
    p = prepare(log_depth, depth, mask, True, min_valid, "depth")
    g = p.log_depth - torch.log(p.target)
    mean = mean_valid(g, p)
    # Centred form: the same value as mean(g^2) - mean(g)^2 but without the cancellation.
    centred = mean_valid((g - mean.view(-1, 1, 1, 1)) ** 2, p)
    loss = centred + (1.0 - variance_focus) * mean**2
    return zero_unless(p.enough, loss)
