"""Multi-scale gradient losses on a residual map: MiDaS gradient matching, MegaDepth, LeReS MSGIL.

All three sum, over ``num_scales`` scales, the L1 of horizontal and vertical differences of a
residual ``R``; they differ in the space of ``R`` and in the pixel stride of the difference.
"""

from __future__ import annotations

import torch
from torch import Tensor

from gp2.losses.core import float32_no_autocast, prepare, zero_unless


def multiscale_gradient(
    residual: Tensor, valid: Tensor, num_scales: int = 4, step: int = 1
) -> Tensor:
    """``sum_k sum_i (|dx R^k_i| + |dy R^k_i|) / M_k`` per image, ``[B]``.

    ``R^k`` is ``residual`` subsampled by plain slicing with stride ``2**k``; ``d`` is the
    difference between pixels ``step`` apart at that scale, counted where both are valid;
    ``M_k`` is the number of valid pixels at scale ``k`` (a scale without any gives 0).

    Args:
        residual: ``[B,1,H,W]``, finite at every pixel (sanitise invalid ones with a where).
        valid: bool ``[B,1,H,W]``.
        num_scales: number of scales ``K``.
        step: pixel distance of the difference (1: MiDaS, MegaDepth; 2: LeReS MSGIL).
    """
    total = residual.new_zeros(residual.shape[0])
    for k in range(num_scales):
        stride = 2**k
        r, m = residual[..., ::stride, ::stride], valid[..., ::stride, ::stride]
        dx = (r[..., step:] - r[..., :-step]).abs()
        dy = (r[..., step:, :] - r[..., :-step, :]).abs()
        mx, my = m[..., step:] & m[..., :-step], m[..., step:, :] & m[..., :-step, :]
        # residual is finite everywhere, so weighting by the pair mask is exact (and fast)
        summed = (dx * mx).sum(dim=(1, 2, 3)) + (dy * my).sum(dim=(1, 2, 3))
        count = m.sum(dim=(1, 2, 3))
        total = total + torch.where(count > 0, summed / count.clamp(min=1), 0.0)
    return total


@float32_no_autocast
def megadepth_gradient_loss(
    log_depth: Tensor, depth: Tensor, mask: Tensor, num_scales: int = 4, min_valid: int = 10
) -> Tensor:
    """MegaDepth's multi-scale scale-invariant gradient loss (Li & Snavely 2018), ``[B]``.

    ``R = log_depth - log(depth)``; :func:`multiscale_gradient` over ``num_scales`` scales with
    neighbouring-pixel differences. Invariant to ``depth -> s * depth`` and ``log_depth + c``.

    Args:
        log_depth: predicted natural-log depth ``[B,1,H,W]``.
        depth: target depth ``[B,1,H,W]``, any positive scale; ``<= 0`` counts as invalid.
        mask: bool ``[B,1,H,W]``, True = valid.
        num_scales: number of scales (4 in MegaDepth).
        min_valid: images with fewer valid pixels give exactly 0.
    """
    p = prepare(log_depth, depth, mask, True, min_valid, "depth")
    residual = p.log_depth - torch.log(p.target)
    return zero_unless(p.enough, multiscale_gradient(residual, p.valid, num_scales, step=1))
