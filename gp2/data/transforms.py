"""Joint, geometry-aware augmentations on the sample contract, and the training collate.

Every transform is ``transform(sample, rng) -> sample`` on a sample of docs/design.md §2 (torch
``[C,H,W]`` tensors) and draws all its randomness from ``rng``, so one seed gives one draw.
Geometric steps move every spatial map (image, target, mask, normals, plane_id and any other
``[C,H,W]`` tensor of the image's size) and the intrinsics together. The steps are
:class:`Resize`, :class:`Pad`, :class:`Crop`, :class:`HFlip`, :class:`ColorJitter`;
:class:`RandomScaleCrop` is resize + pad + random crop in one resample, which the training
augmentation (:func:`build_train_transform`) uses for speed.

Conventions:
- Pixel ``u`` is the centre of column ``u`` (0-based), as in ``gp2.geometry.unproject``.
  Per step: resize by ``s``: ``f' = f s``, ``u0' = (u0 + 0.5) s - 0.5`` (cv2's resize uses the
  same centre convention); crop at ``x0``: ``u0' = u0 - x0``; pad left ``p``: ``u0' = u0 + p``;
  horizontal flip: ``u0' = (W - 1) - u0`` and the scene is mirrored (``x -> -x``: normals flip
  their x component).
- Targets and masks are never blended across the valid/invalid boundary. The default,
  ``target_interp="nearest"``, copies each output pixel from the source pixel nearest to its
  centre (no flying pixels at depth edges, the usual choice for depth training).
  ``"linear"`` is mask-aware bilinear: it interpolates ``target * mask`` and ``mask``, keeps
  only pixels whose 2x2 support was valid (up to 1e-4 of its weight) and inside the image,
  and divides. Depth is interpolated as inverse depth, which is affine in ``(u, v)`` on a
  plane, so planes stay exactly planar; disparity is affine in inverse depth too and is
  interpolated as it is. (Bilinear blends foreground and background at depth edges where both
  are valid; hence nearest by default.)
- Target values are left unchanged by a resize: z-depth belongs to the 3D point, not the pixel
  grid, and UTSS disparities are up to an unknown scale (and shift) anyway, which absorbs the
  ``s`` that a pixel disparity would pick up.
- Reduced decoding (``reduced_decode``, see ``gp2.data.io``): when :class:`RandomScaleCrop` will
  shrink an image by ``r >= 2`` anyway, its :meth:`~RandomScaleCrop.decode_hint` lets the reader
  decode the JPEG at ``1/r`` and :func:`reduce_maps` brings the maps and intrinsics onto that
  grid exactly as ``Resize`` to ``1/r`` would (nearest or mask-aware linear), so the sample is
  the full-resolution one resized by ``1/r`` with the image's area filter replaced by the DCT's.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from gp2.data.base import RawSample, Transform
from gp2.data.io import DecodeHint, Reduction
from gp2.geometry import resize_affine
from gp2.structures import Sample, TargetKind

# How each known spatial key is resampled (kind) and what fills padding. Other [C,H,W]
# tensors are handled by dtype: bool like a mask, integers like labels, floats nearest.
SPATIAL_KEYS: dict[str, tuple[str, float]] = {
    "image": ("image", 0.0),
    "target": ("target", 0.0),
    "mask": ("mask", 0.0),
    "normals": ("nearest", 0.0),
    "plane_id": ("nearest", -1.0),
}
TARGET_INTERPS = ("nearest", "linear")
GREY_WEIGHTS = (0.299, 0.587, 0.114)  # ITU-R BT.601 luma of RGB
_FULL_SUPPORT = 1.0 - 1e-4  # interpolated mask at or above this: no invalid pixel took part


def _size(sample: Sample) -> tuple[int, int]:
    return int(sample["image"].shape[-2]), int(sample["image"].shape[-1])


def _spatial_items(sample: Sample) -> list[tuple[str, torch.Tensor, str, float]]:
    """(key, tensor, kind, fill) for every [C,H,W] map of the sample."""
    height, width = _size(sample)
    items = []
    for key, value in sample.items():
        if not isinstance(value, torch.Tensor):
            continue
        if value.ndim == 2 and tuple(value.shape) == (height, width):
            raise ValueError(
                f"sample {sample.get('id', '?')!r}: {key} is [H,W]; give spatial maps a channel "
                f"axis ([1,H,W]) so that the transforms can move them with the image"
            )
        if value.ndim != 3:
            continue
        if tuple(value.shape[-2:]) != (height, width):
            if key in SPATIAL_KEYS:
                raise ValueError(
                    f"sample {sample.get('id', '?')!r}: {key} is {tuple(value.shape)} but the "
                    f"image is {height}x{width}; every map of a sample must share its size"
                )
            continue
        if key in SPATIAL_KEYS:
            kind, fill = SPATIAL_KEYS[key]
        elif value.dtype == torch.bool:
            kind, fill = "nearest", 0.0
        else:
            kind, fill = "nearest", -1.0 if not value.dtype.is_floating_point else 0.0
        items.append((key, value, kind, fill))
    return items


def _update_intrinsics(sample: Sample, affine: np.ndarray, mirror: bool = False) -> None:
    """``K' = A K`` (``A`` maps old to new pixel coordinates), times ``diag(-1,1,1)`` for a flip."""
    if sample.get("intrinsics") is None:
        return
    k = torch.as_tensor(sample["intrinsics"]).double().numpy()
    k = affine @ k
    if mirror:
        k = k @ np.diag([-1.0, 1.0, 1.0])
    sample["intrinsics"] = torch.from_numpy(k.astype(np.float32))


# --- resampling ---------------------------------------------------------------------------------


def _resize_planes(array: np.ndarray, size_hw: tuple[int, int], interp: int) -> np.ndarray:
    """cv2.resize of each [H,W] plane of a [C,H,W] array (no HWC round trip). Planes may be
    row-strided views (a crop): cv2 reads them in place."""
    height, width = size_hw
    out = np.empty((array.shape[0], height, width), dtype=array.dtype)
    for plane, dst in zip(array, out):
        if plane.strides[-1] != plane.itemsize:
            plane = np.ascontiguousarray(plane)
        cv2.resize(plane, (width, height), dst=dst, interpolation=interp)
    return out


def _resize_nearest(x: torch.Tensor, size_hw: tuple[int, int]) -> torch.Tensor:
    array = x.numpy()
    if array.dtype == np.bool_:
        array = array.view(np.uint8)
    elif array.dtype == np.int64:  # cv2 has no int64; plane ids fit int32
        array = array.astype(np.int32)
    out = _resize_planes(array, size_hw, cv2.INTER_NEAREST_EXACT)  # pixel-centre nearest
    if x.dtype == torch.bool:
        return torch.from_numpy(out.view(np.bool_))  # copies of 0/1 bytes: still bools
    return torch.from_numpy(out).to(x.dtype)


def _resize_image(x: torch.Tensor, size_hw: tuple[int, int]) -> torch.Tensor:
    downscale = size_hw[0] < x.shape[-2] and size_hw[1] < x.shape[-1]
    array = x.float().numpy()
    integer_ratio = x.shape[-2] % size_hw[0] == 0 and x.shape[-1] % size_hw[1] == 0
    if downscale and array.shape[0] == 3 and not integer_ratio:
        # cv2's area filter at a fractional ratio is faster on interleaved channels, with the
        # same sums per channel and so the same values (tests/test_loader_equivalence.py). At
        # an integer ratio it takes a block-average path whose sums differ in the last bit
        # between the layouts, and its linear filter is faster plane by plane.
        interleaved = cv2.merge(list(array))
        out = cv2.resize(interleaved, size_hw[::-1], interpolation=cv2.INTER_AREA)
        return torch.from_numpy(np.ascontiguousarray(out.transpose(2, 0, 1)))
    interp = cv2.INTER_AREA if downscale else cv2.INTER_LINEAR
    return torch.from_numpy(_resize_planes(array, size_hw, interp))


def _inside_source(num_out: int, num_in: int) -> np.ndarray:
    """Output pixels whose centre maps inside the source's outer pixel centres (one axis)."""
    x = (np.arange(num_out) + 0.5) * num_in / num_out - 0.5
    return (x >= -1e-6) & (x <= num_in - 1 + 1e-6)


def _resize_target_linear(
    target: torch.Tensor, mask: torch.Tensor, size_hw: tuple[int, int], inverse: bool
) -> tuple[torch.Tensor, torch.Tensor]:
    """Mask-aware bilinear interpolation: full valid support required, valid support only.

    Bilinear even when shrinking: it samples the affine inverse depth of a plane exactly, where
    area averaging of pixels (as constants) would bend it near partly covered pixels. Pixels
    beyond the outer source centres would be extrapolated by cv2's border replication and
    count as outside the support.
    """
    valid = mask.numpy()
    values = target.numpy().astype(np.float32)
    safe = np.where(valid, values, 1.0)
    values = np.where(valid, 1.0 / safe if inverse else values, 0.0).astype(np.float32)
    weight = _resize_planes(valid.astype(np.float32), size_hw, cv2.INTER_LINEAR)
    total = _resize_planes(values, size_hw, cv2.INTER_LINEAR)
    rows = _inside_source(size_hw[0], target.shape[-2])
    cols = _inside_source(size_hw[1], target.shape[-1])
    keep = (weight >= _FULL_SUPPORT) & rows[:, None] & cols[None, :]
    mean = total / np.where(keep, weight, 1.0)
    if inverse:
        mean = 1.0 / np.where(keep, mean, 1.0)
    out = np.where(keep, mean, 0.0).astype(np.float32)
    return torch.from_numpy(out), torch.from_numpy(keep)


def resize_sample(
    sample: Sample, size_hw: tuple[int, int], target_interp: str = "nearest"
) -> Sample:
    """Resize every map of ``sample`` to ``size_hw`` (rows, columns) and update the intrinsics."""
    if target_interp not in TARGET_INTERPS:
        raise ValueError(f"target_interp must be one of {TARGET_INTERPS}, got {target_interp!r}")
    height, width = _size(sample)
    new_h, new_w = int(size_hw[0]), int(size_hw[1])
    if (new_h, new_w) == (height, width):
        return sample
    out = dict(sample)
    for key, value, kind, _ in _spatial_items(sample):
        if kind == "image":
            out[key] = _resize_image(value, (new_h, new_w))
        elif kind == "target" and target_interp == "linear":
            inverse = sample.get("target_kind", TargetKind.DEPTH) == TargetKind.DEPTH
            out["target"], out["mask"] = _resize_target_linear(
                value, sample["mask"], (new_h, new_w), inverse
            )
        elif not (kind == "mask" and target_interp == "linear"):
            out[key] = _resize_nearest(value, (new_h, new_w))
    # Actual per-axis factors (the sizes are rounded), centre convention.
    _update_intrinsics(out, np.array(resize_affine(new_w / width, new_h / height)))
    return out


def reduce_maps(raw: RawSample, reduction: Reduction | None, target_kind: str) -> RawSample:
    """An adapter's ``read`` output whose image was decoded at ``1/r`` (``gp2.data.io``), with
    its full-resolution maps brought onto the image's grid as ``resize_sample`` to ``1/r`` would:
    the target (with its mask) nearest or mask-aware linear as ``reduction.target_interp`` says,
    other ``[H,W(,C)]`` maps nearest, intrinsics scaled by exactly ``1/r``.

    Nearest at exactly ``1/r`` copies source pixel ``r k + r // 2`` (cv2's INTER_NEAREST_EXACT
    choice): a strided view, no blend, so no invalid pixel leaks into a valid one.
    """
    if reduction is None:
        return raw
    r, (height, width) = reduction.factor, reduction.size
    out = dict(raw)
    for key, value in raw.items():
        if key in ("image", "intrinsics") or not isinstance(value, np.ndarray) or value.ndim < 2:
            continue
        if value.shape[:2] != reduction.full_size:
            raise ValueError(
                f"{key} {value.shape} is not [H,W,...] of the image {reduction.full_size}"
            )
        out[key] = value[r // 2 :: r, r // 2 :: r][:height, :width]
    if reduction.target_interp == "linear":
        out["target"], out["mask"] = _reduce_target_linear(raw, reduction, target_kind)
    if raw.get("intrinsics") is not None:
        affine = np.array(resize_affine(1.0 / r, 1.0 / r))
        out["intrinsics"] = affine @ np.asarray(raw["intrinsics"])
    return out


def _reduce_target_linear(
    raw: RawSample, reduction: Reduction, target_kind: str
) -> tuple[np.ndarray, np.ndarray]:
    """Mask-aware linear ``1/r`` of the kept source blocks; invalid as ``to_sample`` will say."""
    height, width = reduction.size
    keep = (slice(0, height * reduction.factor), slice(0, width * reduction.factor))
    target = np.ascontiguousarray(raw["target"][keep], np.float32)
    valid = np.isfinite(target)
    if raw.get("mask") is not None:
        valid &= raw["mask"][keep]
    if target_kind == TargetKind.DEPTH:
        valid &= target > 0
    target, mask = _resize_target_linear(
        torch.from_numpy(target)[None],
        torch.from_numpy(valid)[None],
        (height, width),
        inverse=target_kind == TargetKind.DEPTH,
    )
    return target[0].numpy(), mask[0].numpy()


def crop_sample(sample: Sample, top: int, left: int, height: int, width: int) -> Sample:
    """The window ``[top:top+height, left:left+width]`` of every map (views of the input);
    it must lie inside."""
    full_h, full_w = _size(sample)
    if top < 0 or left < 0 or top + height > full_h or left + width > full_w:
        raise ValueError(
            f"sample {sample.get('id', '?')!r}: crop {height}x{width} at ({top}, {left}) leaves "
            f"the {full_h}x{full_w} image; pad first (Pad) or crop smaller"
        )
    out = dict(sample)
    for key, value, _, _ in _spatial_items(sample):
        out[key] = value[:, top : top + height, left : left + width]  # a view: no copy
    _update_intrinsics(out, np.array([[1.0, 0, -left], [0, 1.0, -top], [0, 0, 1.0]]))
    return out


def pad_sample(sample: Sample, top: int, left: int, bottom: int, right: int) -> Sample:
    """Pad every map (image and target 0, mask False, plane ids -1) and shift the intrinsics."""
    if min(top, left, bottom, right) < 0:
        raise ValueError(f"padding must be >= 0, got {(top, left, bottom, right)}")
    if top == left == bottom == right == 0:
        return sample
    height, width = _size(sample)
    out = dict(sample)
    for key, value, _, fill in _spatial_items(sample):
        shape = (value.shape[0], height + top + bottom, width + left + right)
        padded = torch.full(shape, fill, dtype=value.dtype)
        padded[:, top : top + height, left : left + width] = value
        out[key] = padded
    _update_intrinsics(out, np.array([[1.0, 0, left], [0, 1.0, top], [0, 0, 1.0]]))
    return out


def hflip_sample(sample: Sample) -> Sample:
    """Mirror left-right: maps flipped, normals' x negated, ``u0' = (W - 1) - u0``."""
    _, width = _size(sample)
    out = dict(sample)
    for key, value, _, _ in _spatial_items(sample):
        out[key] = torch.flip(value, dims=(-1,))
    if isinstance(out.get("normals"), torch.Tensor):
        out["normals"][0].neg_()  # the flipped copy; the input is untouched
    _update_intrinsics(out, np.array([[-1.0, 0, width - 1], [0, 1.0, 0], [0, 0, 1.0]]), True)
    return out


# --- the transforms -----------------------------------------------------------------------------


def _pair(size: int | Sequence[int]) -> tuple[int, int]:
    if isinstance(size, int):
        return size, size
    if len(size) != 2 or min(size) < 1:
        raise ValueError(f"a size is (height, width) of positive ints, got {size!r}")
    return int(size[0]), int(size[1])


@dataclass(frozen=True)
class Resize:
    """Resize by ``(shorter_side / min(H, W) if shorter_side else 1) * U(scale)``.

    ``scale=(1.0, 1.2)`` is the small scale jitter; ``shorter_side=384`` brings every
    dataset to the same resolution first. Sizes are rounded, the intrinsics use the exact
    per-axis factor that results.
    """

    shorter_side: int | None = None
    scale: tuple[float, float] = (1.0, 1.0)
    target_interp: str = "nearest"

    def __post_init__(self) -> None:
        low, high = self.scale
        if not 0 < low <= high or not np.isfinite(high):
            raise ValueError(f"scale must be (low, high) with 0 < low <= high, got {self.scale}")
        if self.shorter_side is not None and self.shorter_side < 1:
            raise ValueError(f"shorter_side must be a positive int, got {self.shorter_side}")
        if self.target_interp not in TARGET_INTERPS:
            raise ValueError(f"target_interp must be one of {TARGET_INTERPS}")

    def __call__(self, sample: Sample, rng: np.random.Generator) -> Sample:
        height, width = _size(sample)
        factor = self.shorter_side / min(height, width) if self.shorter_side else 1.0
        low, high = self.scale
        factor *= float(rng.uniform(low, high)) if high > low else low
        size = (max(1, round(height * factor)), max(1, round(width * factor)))
        return resize_sample(sample, size, self.target_interp)


@dataclass(frozen=True)
class Pad:
    """Pad to at least ``size`` (height, width), the image centred in the canvas."""

    size: tuple[int, int]

    def __call__(self, sample: Sample, rng: np.random.Generator) -> Sample:
        height, width = _size(sample)
        extra_h, extra_w = max(0, self.size[0] - height), max(0, self.size[1] - width)
        top, left = extra_h // 2, extra_w // 2
        return pad_sample(sample, top, left, extra_h - top, extra_w - left)


@dataclass(frozen=True)
class Crop:
    """A ``size`` window at a uniformly random position (``center=False``) or the centre."""

    size: tuple[int, int]
    center: bool = False

    def __call__(self, sample: Sample, rng: np.random.Generator) -> Sample:
        height, width = _size(sample)
        crop_h, crop_w = self.size
        if crop_h > height or crop_w > width:
            raise ValueError(
                f"sample {sample.get('id', '?')!r}: {height}x{width} is smaller than the crop "
                f"{crop_h}x{crop_w}; put Pad({self.size}) before the crop"
            )
        if self.center:
            top, left = (height - crop_h) // 2, (width - crop_w) // 2
        else:
            top = int(rng.integers(0, height - crop_h + 1))
            left = int(rng.integers(0, width - crop_w + 1))
        return crop_sample(sample, top, left, crop_h, crop_w)


@dataclass(frozen=True)
class RandomScaleCrop:
    """Resize (shorter side, then a random zoom), pad and random-crop to ``size`` in one resample.

    The zoom ``z = (shorter_side / min(H, W) if shorter_side else 1) * U(scale)`` fixes a
    source window of ``round(size / z)`` pixels; the window is padded (if the image is
    smaller) and placed uniformly at random, cropped, and resized to exactly ``size``. The
    same distribution as ``Resize -> Pad -> Crop`` up to rounding, but only the ``size``
    output is resampled, not the whole zoomed image.
    """

    size: tuple[int, int]
    scale: tuple[float, float] = (1.0, 1.0)
    shorter_side: int | None = None
    target_interp: str = "nearest"
    reduced_decode: bool = False

    def __post_init__(self) -> None:
        Resize(self.shorter_side, self.scale, self.target_interp)  # same validation

    @property
    def decode_hint(self) -> DecodeHint | None:
        """Its largest zoom, for reading JPEGs at reduced resolution (``reduced_decode``)."""
        if not self.reduced_decode:
            return None
        return DecodeHint(self.shorter_side, self.scale[1], self.target_interp)

    def __call__(self, sample: Sample, rng: np.random.Generator) -> Sample:
        height, width = _size(sample)
        zoom = self.shorter_side / min(height, width) if self.shorter_side else 1.0
        low, high = self.scale
        zoom *= float(rng.uniform(low, high)) if high > low else low
        window = (max(1, round(self.size[0] / zoom)), max(1, round(self.size[1] / zoom)))
        sample = Pad(window)(sample, rng)
        sample = Crop(window)(sample, rng)
        return resize_sample(sample, self.size, self.target_interp)


@dataclass(frozen=True)
class HFlip:
    """Horizontal flip with probability ``p``."""

    p: float = 0.5

    def __call__(self, sample: Sample, rng: np.random.Generator) -> Sample:
        return hflip_sample(sample) if rng.random() < self.p else sample


@dataclass(frozen=True)
class ColorJitter:
    """Brightness, contrast and saturation factors each ``U(1 - s, 1 + s)``; image only.

    Targets, masks and intrinsics are untouched: photometric changes do not move geometry.
    """

    strength: float = 0.2

    def __post_init__(self) -> None:
        if not 0.0 <= self.strength < 1.0:
            raise ValueError(f"color jitter strength must be in [0, 1), got {self.strength}")

    def __call__(self, sample: Sample, rng: np.random.Generator) -> Sample:
        s = self.strength
        b, c, sat = (float(f) for f in rng.uniform(1.0 - s, 1.0 + s, size=3))
        image = sample["image"]
        # brightness x*b, contrast (x - m)*c + m (m: mean grey), saturation (x - g)*sat + g
        # (g: grey of x) fold into one colour matrix: x' = sat*c*b x + (1-sat)*c*b g + (1-c)*b m.
        weights = torch.tensor(GREY_WEIGHTS, dtype=image.dtype)
        mean_grey = float(weights @ image.reshape(3, -1).mean(dim=1))
        matrix = torch.eye(3, dtype=image.dtype) * (sat * c * b)
        matrix += ((1.0 - sat) * c * b) * weights.expand(3, 3)
        offset = torch.full((3, 1), (1.0 - c) * b * mean_grey, dtype=image.dtype)
        out = torch.addmm(offset, matrix, image.reshape(3, -1)).reshape(image.shape)
        return {**sample, "image": out.clamp_(0.0, 1.0)}


class Compose:
    """Apply transforms in order, all drawing from the same ``rng``."""

    def __init__(self, transforms: Sequence[Transform]) -> None:
        self.transforms = list(transforms)

    @property
    def decode_hint(self) -> DecodeHint | None:
        """The first step's hint: only a resize that comes first sees the image as decoded."""
        return getattr(self.transforms[0], "decode_hint", None) if self.transforms else None

    def __call__(self, sample: Sample, rng: np.random.Generator) -> Sample:
        check_sample(sample)
        for transform in self.transforms:
            sample = transform(sample, rng)
        return sample

    def __repr__(self) -> str:
        return f"Compose({self.transforms!r})"


def check_sample(sample: Sample) -> None:
    """``ValueError`` (naming the sample) unless image/target/mask follow docs/design.md §2."""
    name = sample.get("id", "?")
    image, target, mask = sample.get("image"), sample.get("target"), sample.get("mask")
    if not all(isinstance(x, torch.Tensor) for x in (image, target, mask)):
        raise ValueError(f"sample {name!r}: image, target and mask must be torch tensors")
    if image.ndim != 3 or image.shape[0] != 3:
        raise ValueError(f"sample {name!r}: image must be [3,H,W], got {tuple(image.shape)}")
    hw = tuple(image.shape[-2:])
    for key, x in (("target", target), ("mask", mask)):
        if x.ndim != 3 or x.shape[0] != 1 or tuple(x.shape[-2:]) != hw:
            raise ValueError(f"sample {name!r}: {key} must be [1,{hw[0]},{hw[1]}], got {x.shape}")
    if mask.dtype != torch.bool:
        raise ValueError(f"sample {name!r}: mask must be bool, got {mask.dtype}")


def build_train_transform(
    crop_size: int | Sequence[int] = (384, 384),
    hflip: float = 0.5,
    scale_jitter: tuple[float, float] = (1.0, 1.2),
    color_jitter: float = 0.2,
    resize_shorter: int | None = None,
    target_interp: str = "nearest",
    reduced_decode: bool = True,
) -> Compose:
    """The training augmentation: resize (+ jitter), pad and random crop (fused, see
    :class:`RandomScaleCrop`), horizontal flip, colour jitter.

    Args:
        crop_size: output (height, width) in pixels; every sample comes out this size.
        hflip: probability of a horizontal flip.
        scale_jitter: resize factor range, applied after ``resize_shorter``.
        color_jitter: brightness/contrast/saturation strength (0 disables).
        resize_shorter: bring the shorter side to this many pixels first (None: keep).
        target_interp: ``"nearest"`` or mask-aware ``"linear"`` for the target (module doc).
        reduced_decode: let the readers decode a JPEG at 1/2 or 1/4 when the resize
            shrinks it at least that much anyway (module doc; ``scripts/benchmark_data.py``
            measures its speed and its difference from full decoding).
    """
    steps: list[Callable] = [
        RandomScaleCrop(
            _pair(crop_size), tuple(scale_jitter), resize_shorter, target_interp, reduced_decode
        )
    ]
    if hflip > 0:
        steps.append(HFlip(hflip))
    if color_jitter > 0:
        steps.append(ColorJitter(color_jitter))
    return Compose(steps)
