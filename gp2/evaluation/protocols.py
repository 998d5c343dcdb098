"""The evaluation protocols of the official GP² code, one table for every benchmark.

A protocol fixes what happens between a prediction and its numbers (docs/design.md §6, §10):
1. crop ``border_crop`` pixels off every side of every per-pixel map, before anything else;
2. valid GT pixels: the dataset's mask and ``min_depth < d* < depth_cap`` (metres);
3. align the prediction on exactly those pixels, both ways (``gp2.evaluation.scoring``):
   - ``Alignment.SCALE``: shift the log-depth by ``median(log d* - l)``, then ``exp``;
   - ``Alignment.SCALE_SHIFT`` (MiDaS): least-squares ``a*D + b ~ 1/d*`` in disparity, floor at
     ``1/cap``, invert;
4. metrics on the same pixels; the protocol's ``headline`` metric is the one the paper reports.

A protocol with ordinal ground truth (``GroundTruth.ORDINAL``, DIW) scores instead the order of
one pair of points per image (WHDR), from the prediction resized to the image: both alignments
keep the order, so ``scale`` reads the map resized in its own space, ``scale_shift`` the one
resized in disparity (the official UTS and UTSS paths).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from torch import Tensor

from gp2.registry import Registry
from gp2.structures import Sample

# The per-pixel maps of a sample that a border crop cuts (those present).
PIXEL_MAPS = ("image", "target", "mask", "normals", "plane_id", "sky")


class GroundTruth(str, Enum):
    """What a benchmark's ground truth is, hence how a sample is scored."""

    DENSE = "dense"  # depth per pixel: aligned, per-pixel metrics
    ORDINAL = "ordinal"  # the depth order of point pairs (the sample's ``ordinal``): WHDR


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
        needs_root: the dataset is read from a folder; False for a procedural one, which is
            rendered when no root is given.
        ground_truth: dense depth, or ordinal pairs (see :class:`GroundTruth`).
    """

    name: str
    depth_cap: float
    headline: str
    border_crop: int = 0
    min_depth: float = 1e-8
    points: bool = False
    split: str = "test"
    needs_root: bool = True
    ground_truth: GroundTruth = GroundTruth.DENSE


# The one table. Caps and headline metrics follow the official config (NYU/TUM -> delta1,
# Sintel/ETH3D -> rel, DIW -> whdr); iBims-1 cap 10 and 2D-3D-S cap 20 are our choices (no
# reference code).
PROTOCOLS: Registry[Protocol] = Registry("protocol")
for _protocol in (
    Protocol("nyu", depth_cap=10.0, headline="delta1_err", border_crop=8),
    Protocol("tum", depth_cap=10.0, headline="delta1_err"),
    Protocol("sintel", depth_cap=72.0, headline="rel"),
    Protocol("eth3d", depth_cap=72.0, headline="rel"),
    # The ETH3D site's own images and GT (adapter eth3d_raw): the paper's cap, not its data.
    Protocol("eth3d_raw", depth_cap=72.0, headline="rel"),
    Protocol("ibims1", depth_cap=10.0, headline="rel"),
    Protocol("stanford2d3ds", depth_cap=20.0, headline="point_rmse", points=True),
    # DIW (official eval): WHDR of the one ordinal pair per image; no depth, so no cap.
    Protocol("diw", depth_cap=math.inf, headline="whdr", ground_truth=GroundTruth.ORDINAL),
    Protocol("synthetic", depth_cap=80.0, headline="delta1_err", points=True, needs_root=False),
):
    PROTOCOLS.register(_protocol.name)(_protocol)


def get_protocol(name: str) -> Protocol:
    """The protocol ``name``; ``KeyError`` listing the known ones (and the closest) otherwise."""
    return PROTOCOLS.get(name)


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


def crop_border_sample(sample: Sample, pixels: int) -> Sample:
    """The sample with every per-pixel map (``PIXEL_MAPS``) border-cropped and the principal
    point moved."""
    if pixels == 0:
        return sample
    cropped = dict(sample)
    for key in PIXEL_MAPS:
        if sample.get(key) is not None:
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
