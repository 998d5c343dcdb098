"""MiDaS losses (Ranftl et al., TPAMI 2020): trimmed shift-scale-invariant L1 + gradient matching.

Everything is in disparity space (``D = exp(-log_depth)``); per image over valid pixels only
(the widely copied ``TrimmedProcrustesLoss`` takes the median over the whole image and trims
over the whole batch; this does not).
"""

from __future__ import annotations

import torch
from torch import Tensor

from gp2.geometry import masked_mean, masked_median, num_valid
from gp2.losses.core import float32_no_autocast, prepare, zero_unless
from gp2.losses.gradient import multiscale_gradient


def normalise_median_mad(x: Tensor, valid: Tensor, eps: float = 1e-6) -> Tensor:
    """``(x - median) / mean|x - median|`` per image over valid pixels (MAD floored by ``eps``)."""
    median = masked_median(x, valid).view(-1, 1, 1, 1)
    mad = masked_mean((x - median).abs(), valid).clamp(min=eps).view(-1, 1, 1, 1)
    return (x - median) / mad


def trimmed_abs_sum(residual: Tensor, valid: Tensor, trim: float) -> Tensor:
    """Sum of the smallest ``floor((1 - trim) * M)`` values of ``|residual|`` per image, ``[B]``."""
    inf = torch.full((), float("inf"), device=residual.device)
    flat = torch.where(valid, residual.abs(), inf).flatten(1)
    ordered = torch.sort(flat, dim=1).values
    keep = torch.floor((1.0 - trim) * num_valid(valid).float()).long()
    rank = torch.arange(flat.shape[1], device=flat.device)
    return torch.where(rank.unsqueeze(0) < keep.unsqueeze(1), ordered, 0.0).sum(dim=1)


def midas_terms(
    log_depth: Tensor,
    disparity: Tensor,
    valid: Tensor,
    enough: Tensor,
    trim: float = 0.2,
    num_scales: int = 4,
) -> dict[str, Tensor]:
    """``{"ssi": L_ssitrim, "grad": L_reg}`` on sanitised float32 maps, each ``[B]``."""
    pred_hat = normalise_median_mad(torch.exp(-log_depth), valid)
    target_hat = normalise_median_mad(disparity, valid)
    residual = torch.where(valid, pred_hat - target_hat, 0.0)
    count = num_valid(valid).clamp(min=1).float()
    ssi = trimmed_abs_sum(residual, valid, trim) / (2.0 * count)
    grad = multiscale_gradient(residual, valid, num_scales, step=1)
    return {"ssi": zero_unless(enough, ssi), "grad": zero_unless(enough, grad)}


@float32_no_autocast
def midas_ssi_loss(
    log_depth: Tensor, disparity: Tensor, mask: Tensor, trim: float = 0.2, min_valid: int = 10
) -> Tensor:
    """MiDaS trimmed SSI loss ``L_ssitrim``, per image ``[B]``.

    Prediction ``exp(-log_depth)`` and target disparity are each normalised by their median and
    mean absolute deviation; ``L = (1/2M) * sum of the smallest (1-trim)*M residuals |d - d*|``.

    Args:
        log_depth: predicted natural-log depth ``[B,1,H,W]``.
        disparity: target disparity ``[B,1,H,W]``, any positive scale, any shift.
        mask: bool ``[B,1,H,W]``, True = valid.
        trim: fraction of the largest residuals dropped (0.2 in MiDaS).
        min_valid: images with fewer valid pixels give exactly 0.
    """
    p = prepare(log_depth, disparity, mask, False, min_valid, "disparity")
    return midas_terms(p.log_depth, p.target, p.valid, p.enough, trim, 0)["ssi"]


@float32_no_autocast
def midas_gradient_loss(
    log_depth: Tensor, disparity: Tensor, mask: Tensor, num_scales: int = 4, min_valid: int = 10
) -> Tensor:
    """MiDaS gradient-matching loss ``L_reg`` on the median/MAD-normalised residual, ``[B]``.

    Same arguments as :func:`midas_ssi_loss`; ``num_scales`` scales (4 in MiDaS).
    """
    p = prepare(log_depth, disparity, mask, False, min_valid, "disparity")
    return midas_terms(p.log_depth, p.target, p.valid, p.enough, 0.0, num_scales)["grad"]


@float32_no_autocast
def midas_loss(
    log_depth: Tensor,
    disparity: Tensor,
    mask: Tensor,
    alpha: float = 0.5,
    trim: float = 0.2,
    num_scales: int = 4,
    min_valid: int = 10,
) -> Tensor:
    """The MiDaS objective ``L_ssitrim + alpha * L_reg`` per image ``[B]`` (alpha 0.5, K = 4)."""
    p = prepare(log_depth, disparity, mask, False, min_valid, "disparity")
    terms = midas_terms(p.log_depth, p.target, p.valid, p.enough, trim, num_scales)
    return terms["ssi"] + alpha * terms["grad"]
