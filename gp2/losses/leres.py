"""LeReS losses (Yin et al., CVPR 2021): ILNR, edge-guided ranking and MSGIL.

Unlike L_UTSS, LeReS normalises only the ground truth: the network output ``prediction`` is
compared *raw* with the normalised target, so the network learns to emit an affine-normalised
map. The functions here therefore take a raw ``prediction`` in the target's own space; the
``leres`` registry entry says how a log-depth output is mapped onto it.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from gp2.geometry import num_valid
from gp2.losses.core import float32_no_autocast, mean_valid, prepare, zero_unless
from gp2.losses.gradient import multiscale_gradient


@torch.no_grad()
def trimmed_mean_std(x: Tensor, valid: Tensor, trim: float = 0.1) -> tuple[Tensor, Tensor]:
    """Mean and std ``[B]`` of the valid values after dropping the lowest and highest ``trim``."""
    inf = torch.full((), float("inf"), device=x.device)
    ordered = torch.sort(torch.where(valid, x, inf).flatten(1), dim=1).values
    count = num_valid(valid)
    low = torch.floor(trim * count.float()).long().unsqueeze(1)
    rank = torch.arange(ordered.shape[1], device=x.device).unsqueeze(0)
    keep = (rank >= low) & (rank < count.unsqueeze(1) - low)
    kept = keep.sum(dim=1).clamp(min=1)
    mean = torch.where(keep, ordered, 0.0).sum(dim=1) / kept
    var = torch.where(keep, (ordered - mean.unsqueeze(1)) ** 2, 0.0).sum(dim=1) / kept
    return mean, var.sqrt()


def ilnr_normalise(target: Tensor, valid: Tensor, trim: float = 0.1) -> Tensor:
    """``(g - mu) / (sigma + 1e-8)`` with LeReS's trimmed per-image statistics of the target."""
    mean, std = trimmed_mean_std(target, valid, trim)
    return (target - mean.view(-1, 1, 1, 1)) / (std.view(-1, 1, 1, 1) + 1e-8)


@float32_no_autocast
def ilnr_loss(
    prediction: Tensor, target: Tensor, mask: Tensor, trim: float = 0.1, min_valid: int = 10
) -> Tensor:
    """LeReS image-level normalised regression loss (``MEADSTD_TANH_NORM_Loss``), ``[B]``.

    ``g_hat = (g - mu) / (sigma + 1e-8)``, mu and sigma over the valid target values without the
    lowest and highest ``trim`` fraction; ``L = mean|g_hat - p| + mean|tanh(g_hat/100) -
    tanh(p/100)|`` over valid pixels.

    Args:
        prediction: raw network output ``[B,1,H,W]`` in the target's space (not normalised).
        target: target depth or disparity ``[B,1,H,W]``; ``<= 0`` counts as invalid (LeReS).
        mask: bool ``[B,1,H,W]``, True = valid.
        trim: fraction dropped at each end for the statistics (0.1 in LeReS).
        min_valid: images with fewer valid pixels give exactly 0.
    """
    p = prepare(prediction, target, mask, True, min_valid, pred_name="prediction")
    target_hat = ilnr_normalise(p.target, p.valid, trim)
    regress = (target_hat - p.log_depth).abs()
    squash = (torch.tanh(target_hat / 100.0) - torch.tanh(p.log_depth / 100.0)).abs()
    return zero_unless(p.enough, mean_valid(regress + squash, p))


@float32_no_autocast
def msgil_loss(
    prediction: Tensor, target: Tensor, mask: Tensor, num_scales: int = 4, min_valid: int = 10
) -> Tensor:
    """LeReS multi-scale gradient loss (MSGIL) on ``p - g_hat``, 2-pixel differences, ``[B]``.

    Arguments as :func:`ilnr_loss`; ``g_hat`` is the same trimmed normalisation (10 %).
    """
    p = prepare(prediction, target, mask, True, min_valid, pred_name="prediction")
    residual = torch.where(p.valid, p.log_depth - ilnr_normalise(p.target, p.valid), 0.0)
    return zero_unless(p.enough, multiscale_gradient(residual, p.valid, num_scales, step=2))


def sobel_edges(guide: Tensor, threshold: float = 0.1) -> tuple[Tensor, Tensor]:
    """Edges (magnitude >= ``threshold`` * per-image max) and gradient angle of ``[B,1,H,W]``.

    The 3x3 Sobel filters as separable slices (replicate padding): for one-channel maps this
    is several times faster on CPU than ``conv2d``.
    """
    padded = F.pad(guide, (1, 1, 1, 1), mode="replicate")
    dx = padded[..., 2:] - padded[..., :-2]  # central differences, smoothed 1-2-1 across
    dy = padded[..., 2:, :] - padded[..., :-2, :]
    gx = dx[..., :-2, :] + 2.0 * dx[..., 1:-1, :] + dx[..., 2:, :]
    gy = dy[..., :-2] + 2.0 * dy[..., 1:-1] + dy[..., 2:]
    magnitude = torch.sqrt(gx**2 + gy**2)
    peak = magnitude.flatten(1).amax(dim=1).view(-1, 1, 1, 1)
    return (magnitude >= threshold * peak) & (magnitude > 0), torch.atan2(gy, gx)


def _sample(weights: Tensor, count: int, generator: torch.Generator | None) -> Tensor:
    # A row with no positive weight (no edge, no valid pixel) samples uniformly; its pairs are
    # dropped later by the validity test, so the fallback only keeps multinomial defined.
    empty = weights.sum(dim=1, keepdim=True) <= 0
    weights = torch.where(empty, torch.ones_like(weights), weights)
    return torch.multinomial(weights, count, replacement=True, generator=generator)


@torch.no_grad()
def edge_guided_pairs(
    guide: Tensor, valid: Tensor, num_anchors: int, generator: torch.Generator | None = None
) -> tuple[Tensor, Tensor, Tensor]:
    """LeReS pair sampling: 3 pairs along the gradient at each edge anchor + as many random pairs.

    Returns flat pixel indices ``a, b`` ``[B, 4*num_anchors]`` and ``edge_ok`` (False for the
    edge pairs of an image without edges).
    """
    b, _, h, w = guide.shape
    edges, angle = sobel_edges(guide)
    anchors = _sample(edges.flatten(1).float(), num_anchors, generator)
    theta = angle.flatten(1).gather(1, anchors).unsqueeze(-1)
    row0, col0 = (anchors // w).unsqueeze(-1), (anchors % w).unsqueeze(-1)
    shape = (b, num_anchors, 4)
    dist = torch.randint(2, 31, shape, generator=generator, device=guide.device).to(guide)
    dist = dist * torch.tensor([-1.0, -1.0, 1.0, 1.0]).to(guide)
    rows = (row0 + torch.round(dist * torch.sin(theta)).long()).clamp(0, h - 1)
    cols = (col0 + torch.round(dist * torch.cos(theta)).long()).clamp(0, w - 1)
    line = rows * w + cols  # [B, K, 4]: points a, b, c, d along the gradient
    edge_a = line[..., :3].flatten(1)
    edge_b = line[..., 1:].flatten(1)
    has_edges = edges.flatten(1).any(dim=1, keepdim=True).expand_as(edge_a)
    rand_a = _sample(valid.flatten(1).float(), num_anchors, generator)
    rand_b = _sample(valid.flatten(1).float(), num_anchors, generator)
    a = torch.cat((edge_a, rand_a), dim=1)
    pair_b = torch.cat((edge_b, rand_b), dim=1)
    edge_ok = torch.cat((has_edges, torch.ones_like(rand_a, dtype=torch.bool)), dim=1)
    return a, pair_b, edge_ok


@float32_no_autocast
def edge_ranking_loss(
    prediction: Tensor,
    target: Tensor,
    mask: Tensor,
    image: Tensor | None = None,
    sigma: float = 0.03,
    num_anchors: int = 2048,
    generator: torch.Generator | None = None,
    min_valid: int = 10,
) -> Tensor:
    """LeReS edge-guided ranking loss (``EdgeguidedRankingLoss``), per image ``[B]``.

    Pairs come from edge-guided sampling (Sobel edges of ``image``'s first channel, or of the
    log target when no image is given) plus as many random pairs. With ``r = (g_A+1e-6) /
    (g_B+1e-6)``, a pair is "equal" if ``1/(1+sigma) < r < 1+sigma`` and costs
    ``(p_A - p_B)^2``; otherwise ``log(1 + exp(-l (p_A - p_B)))`` with ``l = sign(log r)``.
    The mean is over pairs whose two pixels are valid.

    Args:
        prediction: raw output ``[B,1,H,W]`` ordered like the target (larger = larger target).
        target: target ``[B,1,H,W]`` (depth or disparity, ``> 0``).
        mask: bool ``[B,1,H,W]``, True = valid.
        image: optional RGB ``[B,3,H,W]`` that guides the edges.
        sigma: relative tolerance of an "equal" pair (0.03 in LeReS).
        num_anchors: edge anchors and random pairs per image (LeReS: the number of edge pixels).
        generator: RNG for the sampling (on the inputs' device), for reproducible losses.
        min_valid: images with fewer valid pixels give exactly 0.
    """
    p = prepare(prediction, target, mask, True, min_valid, pred_name="prediction")
    if image is None:
        fill = mean_valid(torch.log(p.target), p).view(-1, 1, 1, 1)
        guide = torch.where(p.valid, torch.log(p.target), fill)
    elif (
        image.ndim != 4
        or image.shape[:1] + image.shape[2:] != prediction.shape[:1] + prediction.shape[2:]
    ):
        raise ValueError(f"image must be [B,3,H,W] like prediction, got {tuple(image.shape)}")
    else:
        guide = image[:, :1].float()
    a, b, edge_ok = edge_guided_pairs(guide, p.valid, num_anchors, generator)
    pred, gt, ok = p.log_depth.flatten(1), p.target.flatten(1), p.valid.flatten(1)
    pair_ok = ok.gather(1, a) & ok.gather(1, b) & edge_ok
    ratio = (gt.gather(1, a) + 1e-6) / (gt.gather(1, b) + 1e-6)
    equal = (ratio > 1.0 / (1.0 + sigma)) & (ratio < 1.0 + sigma)
    label = torch.where(ratio >= 1.0, 1.0, -1.0)
    diff = pred.gather(1, a) - pred.gather(1, b)
    cost = torch.where(equal, diff**2, F.softplus(-label * diff))
    total = torch.where(pair_ok, cost, 0.0).sum(dim=1)
    count = pair_ok.sum(dim=1)
    return zero_unless(p.enough & (count > 0), total / count.clamp(min=1))
