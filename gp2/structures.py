"""The typed contracts every room of gp2 shares (docs/design.md §2).

A *sample* is what a dataset adapter returns for one image; a *batch* is what the loader's
``collate`` stacks from samples. Both stay plain dicts at run time (cheap to build, to collate
and to pickle into loader workers); these ``TypedDict`` classes make their keys, types and shapes
checkable and greppable. Supervision kinds, alignments and prediction spaces are ``str`` enums:
they compare equal to the strings that configs, manifests and CSV headers hold, so a YAML value
or a column name converts with ``Supervision(value)`` and a typo fails there, with the known names.
"""

from __future__ import annotations

from enum import Enum
from typing import TypedDict

from torch import Tensor


class _Named(str, Enum):
    """A ``str`` enum whose miss names the known values (``Supervision("utz")`` says what is)."""

    @classmethod
    def _missing_(cls, value: object) -> None:
        known = ", ".join(member.value for member in cls)
        raise ValueError(f"{value!r} is not a {cls.__name__}; known: {known}")

    def __str__(self) -> str:
        return self.value


class Supervision(_Named):
    """What a sample's target is known up to (docs/design.md §1)."""

    METRIC = "metric"  # depth in metres
    UTS = "uts"  # depth up to an unknown scale
    UTSS = "utss"  # disparity up to an unknown scale and shift


class TargetKind(_Named):
    """What a sample's ``target`` map holds."""

    DEPTH = "depth"
    DISPARITY = "disparity"


class Alignment(_Named):
    """How an evaluation aligns a prediction to the ground truth before scoring (§6).

    Named by what is fitted, not by the supervision kinds: ``SCALE`` is the median scale in
    log-depth (geometry up to scale, the official "UTS" metrics), ``SCALE_SHIFT`` the
    least-squares scale and shift in disparity (structure only, the official "UTSS" metrics).
    """

    SCALE = "scale"
    SCALE_SHIFT = "scale_shift"


# The alignments' names in result files written before they were named by what is fitted.
LEGACY_ALIGNMENTS = {"uts": Alignment.SCALE.value, "utss": Alignment.SCALE_SHIFT.value,
                     "affine": Alignment.SCALE_SHIFT.value}  # fmt: skip


class PredictionSpace(_Named):
    """The space a prediction map is expressed in; conversions live in ``gp2.geometry``."""

    LOG_DEPTH = "log_depth"
    DEPTH = "depth"
    DISPARITY = "disparity"
    LOG_DISPARITY = "log_disparity"


def gt_grid_fits(image_size: tuple[int, int], gt_size: tuple[int, int], gt_scale: int = 1) -> bool:
    """Whether a GT map of ``gt_size`` ``(H, W)`` lies on the grid of an ``image_size`` image
    coarsened ``gt_scale`` times: each GT side is the image side / ``gt_scale``, rounded down or
    up (a 6048 x 4030 image has a 1512 x 1007 or 1512 x 1008 GT at scale 4). Scale 1: one size.
    """
    if gt_scale < 1:
        raise ValueError(f"gt_scale must be a whole number >= 1, got {gt_scale}")
    return all(
        side // gt_scale <= gt <= -(-side // gt_scale)
        for side, gt in zip(image_size, gt_size, strict=True)
    )


def is_uts(supervision: str) -> bool:
    """Whether a sample takes the UTS term of the GP² loss: metric depth counts as UTS (§3)."""
    return Supervision(supervision) in (Supervision.METRIC, Supervision.UTS)


class _SampleRequired(TypedDict):
    # [H,W] below is the GT grid: the image's own unless the sample has ``gt_scale``.
    image: Tensor  # float32 [3,H,W] (with gt_scale s: about [3,sH,sW]), RGB in [0,1]
    target: Tensor  # float32 [1,H,W]: depth for metric/uts samples, disparity for utss ones
    mask: Tensor  # bool [1,H,W], True = valid; invalid pixels may hold anything
    target_kind: str  # a TargetKind value
    supervision: str  # a Supervision value
    dataset: str
    id: str  # stable across runs: names per-sample CSV rows and prediction files


class Sample(_SampleRequired, total=False):
    """One image from an adapter; optional keys are present only where the dataset has them."""

    intrinsics: Tensor  # float32 [3,3], pixels of this (augmented) image
    # The GT lives on the image's grid coarsened this many times (gt_grid_fits); only where the
    # dataset ships it so (an evaluation set: ETH3D's release). Absent = one grid, scale 1.
    gt_scale: int
    normals: Tensor  # float32 [3,H,W], camera frame (synthetic scenes)
    plane_id: Tensor  # int64 [1,H,W], -1 = no plane (synthetic scenes)
    num_skipped: int  # unreadable samples the adapter replaced to serve this one (training)


class _BatchRequired(TypedDict):
    image: Tensor  # float32 [B,3,H,W]
    target: Tensor  # float32 [B,1,H,W]
    mask: Tensor  # bool [B,1,H,W]
    is_uts: Tensor  # bool [B]: which rows take the UTS term (``is_uts`` of each supervision)
    target_kind: list[str]
    supervision: list[str]
    dataset: list[str]
    id: list[str]


class Batch(_BatchRequired, total=False):
    """Samples stacked by ``gp2.data.loader.collate``; optional keys as in :class:`Sample`."""

    intrinsics: Tensor  # float32 [B,3,3]
    normals: Tensor  # float32 [B,3,H,W]
    plane_id: Tensor  # int64 [B,1,H,W]
    num_skipped_per_sample: list[int]
    num_skipped: int  # sum of num_skipped_per_sample
