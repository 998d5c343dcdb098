"""MiDaS losses (Ranftl et al., TPAMI 2020): trimmed shift-scale-invariant L1 + gradient matching.

Everything is in disparity space (``D = exp(-log_depth)``); per image over valid pixels only
(the widely copied ``TrimmedProcrustesLoss`` takes the median over the whole image and trims
over the whole batch; this does not).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from gp2.geometry import masked_median
from gp2.losses.core import (
    Prepared,
    float32_no_autocast,
    mean_valid,
    prepare,
    safe_disparity,
    zero_unless,
)
from gp2.losses.gradient import multiscale_gradient


def normalise_median_mad(x: Tensor, p: Prepared, eps: float = 1e-6) -> Tensor:
    """``(x - median) / mean|x - median|`` per image over valid pixels (MAD floored by ``eps``)."""
    centred = x - masked_median(x, p.valid).view(-1, 1, 1, 1)
    mad = mean_valid(centred.abs(), p).clamp(min=eps).view(-1, 1, 1, 1)
    return centred / mad


def kept_count(count: Tensor, trim: float) -> Tensor:
    """``floor((1 - trim) * count)``, the residuals an image of ``count`` valid pixels keeps.

    In float64, as ``math.floor`` computes it (a float32 product keeps one fewer at some counts,
    e.g. trim 0.3 and 90 pixels).
    """
    return torch.floor((1.0 - trim) * count.double()).long()


def drop_bound(num_pixels: int, trim: float) -> int:
    """``min(N, floor(trim * N) + 2)``: at least ``count - kept_count(count)`` for every
    ``count <= N``, from the shape alone, for ``0 <= trim <= 1`` and ``N < 2**52``.

    Why: the two float64 roundings in :func:`kept_count` move ``(1 - trim) * count`` by less
    than 1, so it keeps at least ``floor((1 - trim) * count) - 1`` and drops at most
    ``ceil(trim * count) + 1 <= floor(trim * N) + 2``, and rounding ``trim * N`` to float64
    never lowers its ``floor``. At most 2 above the largest drop (tests/test_losses.py).
    """
    return min(num_pixels, math.floor(trim * num_pixels) + 2)


def trimmed_abs_sum(residual: Tensor, valid: Tensor, trim: float) -> Tensor:
    """Sum of the smallest ``floor((1 - trim) * M)`` values of ``|residual|`` per image, ``[B]``.

    Computed as the full sum minus the largest ``M - keep`` (``topk``), about 2x faster than a
    full sort of each image. The top-k is sized by :func:`drop_bound` from the shape, so
    nothing is read back from the device (docs/design.md §7); each image's dropped values are
    summed over that fixed-length vector, zeros past its own count. That regroups the float32
    sum: the values match a top-k sized by the batch's largest drop to float rounding (max
    relative difference 4.3e-7 in ``midas_ssi_loss`` and ``build_loss("midas")``, trim 0.2, on
    500 random batches of 4..384 pixels a side and masks with all, none or 10-40 valid pixels;
    both within 7e-7, relative, of a float64 sum of the same residuals; tests/test_losses.py
    checks against sorting each image). The rounding scales with the full sum (measured within
    2.1e-7 of it), so a trim near 1 leaves a small result with a larger relative error, as
    before. Dropped residuals get zero gradient.
    """
    magnitude = residual.abs()
    count = valid.sum(dim=(1, 2, 3))
    drop = count - kept_count(count, trim)
    flat = torch.where(valid, magnitude, float("-inf")).flatten(1)
    largest = torch.topk(flat, drop_bound(flat.shape[1], trim), dim=1, sorted=True).values
    rank = torch.arange(largest.shape[1], device=flat.device).unsqueeze(0)
    dropped = torch.where(rank < drop.unsqueeze(1), largest, 0.0).sum(dim=1)
    return (magnitude * valid).sum(dim=(1, 2, 3)) - dropped


def midas_terms(
    p: Prepared, disparity: Tensor, trim: float = 0.2, num_scales: int = 4
) -> dict[str, Tensor]:
    """``{"ssi": L_ssitrim, "grad": L_reg}`` on prepared inputs, each ``[B]``.

    ``disparity`` is the sanitised target in disparity space; ``num_scales=0`` skips ``grad``.
    """
    pred_hat = normalise_median_mad(safe_disparity(p.log_depth), p)
    target_hat = normalise_median_mad(disparity, p)
    residual = (pred_hat - target_hat) * p.weight  # 0 at invalid pixels for the gradients
    ssi = trimmed_abs_sum(residual, p.valid, trim) / (2.0 * p.count)
    grad = multiscale_gradient(residual, p.valid, num_scales, step=1)
    return {"ssi": zero_unless(p.enough, ssi), "grad": zero_unless(p.enough, grad)}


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
    return midas_terms(p, p.target, trim, 0)["ssi"]


@float32_no_autocast
def midas_gradient_loss(
    log_depth: Tensor, disparity: Tensor, mask: Tensor, num_scales: int = 4, min_valid: int = 10
) -> Tensor:
    """MiDaS gradient-matching loss ``L_reg`` on the median/MAD-normalised residual, ``[B]``.

    Same arguments as :func:`midas_ssi_loss`; ``num_scales`` scales (4 in MiDaS).
    """
    p = prepare(log_depth, disparity, mask, False, min_valid, "disparity")
    return midas_terms(p, p.target, 0.0, num_scales)["grad"]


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
    terms = midas_terms(p, p.target, trim, num_scales)
    return terms["ssi"] + alpha * terms["grad"]
