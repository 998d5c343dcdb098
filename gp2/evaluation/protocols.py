"""The evaluation protocols of the official GP² code, one table for every benchmark.

A protocol fixes what happens between a prediction and its numbers (reference_impls.md §0.4):
1. crop ``border_crop`` pixels off every side of image, GT and mask, before anything else;
2. valid GT pixels: the dataset's mask and ``min_depth < d* < depth_cap`` (metres);
3. align the prediction on exactly those pixels, both ways:
   - ``uts`` (scale only): shift the log-depth by ``median(log d* - l)``, then ``exp``;
   - ``utss`` (MiDaS): least-squares ``a*D + b ~ 1/d*`` in disparity, floor at ``1/cap``, invert;
4. metrics on the same pixels; the protocol's ``headline`` metric is the one the paper reports.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass

import torch
from torch import Tensor

from gp2.geometry import align_disparity_to_depth

ALIGNMENTS = ("uts", "utss")


@dataclass(frozen=True)
class Protocol:
    """How one benchmark is scored. Depths in metres.

    Attributes:
        name: the benchmark (and default dataset adapter) name.
        depth_cap: GT depths at or beyond this are invalid; also the UTSS disparity floor 1/cap.
        headline: the metric the paper reports for this benchmark.
        border_crop: pixels removed from each side of image, GT and mask before inference.
        min_depth: GT depths at or below this are invalid.
        points: also score camera-frame point clouds (needs the sample's ``intrinsics``).
        split: the split evaluated by default.
    """

    name: str
    depth_cap: float
    headline: str
    border_crop: int = 0
    min_depth: float = 1e-8
    points: bool = False
    split: str = "test"


# The one table. Caps and headline metrics follow the official config (NYU/TUM -> delta1,
# Sintel/ETH3D -> rel); iBims-1 cap 10 and 2D-3D-S cap 20 are our choices (no reference code).
PROTOCOLS: dict[str, Protocol] = {
    p.name: p
    for p in (
        Protocol("nyu", depth_cap=10.0, headline="delta1_err", border_crop=8),
        Protocol("tum", depth_cap=10.0, headline="delta1_err"),
        Protocol("sintel", depth_cap=72.0, headline="rel"),
        Protocol("eth3d", depth_cap=72.0, headline="rel"),
        Protocol("ibims1", depth_cap=10.0, headline="rel"),
        Protocol("stanford2d3ds", depth_cap=20.0, headline="point_rmse", points=True),
        Protocol("synthetic", depth_cap=80.0, headline="delta1_err", points=True),
    )
}

# Which alignment a model's declared output space makes the default one to report.
DEFAULT_ALIGNMENT = {
    "log_depth": "uts",
    "depth": "uts",
    "disparity": "utss",
    "log_disparity": "utss",
}


def get_protocol(name: str) -> Protocol:
    """The protocol ``name``; ``KeyError`` listing the known ones (and the closest) otherwise."""
    if name in PROTOCOLS:
        return PROTOCOLS[name]
    close = difflib.get_close_matches(name, PROTOCOLS, n=1)
    hint = f" Did you mean {close[0]!r}?" if close else ""
    raise KeyError(f"unknown protocol {name!r}.{hint} Known protocols: {', '.join(PROTOCOLS)}")


def protocol_for(dataset: object, protocol: str | Protocol | None = None) -> Protocol:
    """``protocol`` if given, else the dataset's ``protocol`` attribute, else its ``name``."""
    if isinstance(protocol, Protocol):
        return protocol
    name = protocol or getattr(dataset, "protocol", None) or getattr(dataset, "name", None)
    if not name:
        raise ValueError("cannot tell the protocol: pass protocol= or give the dataset a name")
    return get_protocol(str(name))


def crop_border(x: Tensor, pixels: int) -> Tensor:
    """``x[..., p:-p, p:-p]`` for any ``[..., H, W]`` tensor (``pixels == 0``: unchanged)."""
    if pixels == 0:
        return x
    if min(x.shape[-2:]) <= 2 * pixels:
        raise ValueError(f"cannot crop {pixels} px off each side of a {tuple(x.shape[-2:])} map")
    return x[..., pixels:-pixels, pixels:-pixels]


def crop_sample(sample: dict, pixels: int) -> dict:
    """The sample with image, target and mask border-cropped and the principal point moved."""
    if pixels == 0:
        return sample
    cropped = dict(sample)
    for key in ("image", "target", "mask"):
        cropped[key] = crop_border(sample[key], pixels)
    if sample.get("intrinsics") is not None:
        intrinsics = sample["intrinsics"].clone()
        intrinsics[..., 0, 2] -= pixels
        intrinsics[..., 1, 2] -= pixels
        cropped["intrinsics"] = intrinsics
    return cropped


def valid_mask(depth_gt: Tensor, mask: Tensor, protocol: Protocol) -> Tensor:
    """The pixels that are fitted and scored: ``mask & min_depth < d* < cap`` (finite)."""
    return (
        mask
        & depth_gt.isfinite()
        & (depth_gt > protocol.min_depth)
        & (depth_gt < protocol.depth_cap)
    )


def log_median_shift(log_depth_pred: Tensor, depth_gt: Tensor, valid: Tensor) -> Tensor:
    """``t = median(log d* - l)`` over valid pixels per image, ``[B]``: the value of
    ``gp2.geometry.align_log_median`` (the lower median), by selection instead of a full sort
    (a 640x480 sort costs more than the rest of the evaluation)."""
    ok = valid & (depth_gt > 0)
    residual = torch.log(torch.where(ok, depth_gt, 1.0)) - log_depth_pred
    # Invalid pixels go to +inf, above every valid one: the k-th smallest is then the median.
    flat = torch.where(ok, residual, float("inf")).flatten(1)
    counts = ok.flatten(1).sum(dim=1).tolist()
    shifts = [
        row.kthvalue((n - 1) // 2 + 1).values if n else row.new_zeros(())
        for row, n in zip(flat, counts)
    ]
    return torch.stack(shifts)


def align_uts(log_depth_pred: Tensor, depth_gt: Tensor, valid: Tensor) -> Tensor:
    """Scale-only alignment in log space: ``exp(l + median(log d* - l))``, ``[B,1,H,W]``."""
    shift = log_median_shift(log_depth_pred, depth_gt, valid)
    return torch.exp(log_depth_pred + shift.view(-1, 1, 1, 1))


def align_utss(disparity_pred: Tensor, depth_gt: Tensor, valid: Tensor, depth_cap: float) -> Tensor:
    """MiDaS alignment: least squares in disparity, floor at ``1/cap``, invert -> depth."""
    return align_disparity_to_depth(disparity_pred, depth_gt, valid, depth_cap)
