"""File readers shared by the adapters; each failure names the file.

Images come back as float32 ``[H,W,3]`` RGB in [0,1]; depth-like maps as float32 ``[H,W]``.
A 16-bit PNG can only be read through :func:`read_png_uint16`, which asserts the dtype, so that a
16-bit depth map is never silently read as 8-bit.

Reduced decoding: a training transform that will shrink an image by ``r`` or more anyway
publishes a :class:`DecodeHint`; inside :func:`decode_hint` (the training mixture opens it
around each read), :func:`plan_reduction` lets a JPEG be decoded at ``1/r`` in the DCT domain
(libjpeg's scaled IDCT: output pixel ``k`` covers source pixels ``[r k, r k + r)``, the pixel-centre
convention of ``gp2.data.transforms``). A last partial block row/column is dropped, so the
decoded grid is exactly the source grid scaled by ``1/r``; the adapter then brings its maps onto
it with ``gp2.data.transforms.reduce_maps``. Depth-like files are never decoded reduced.
"""

from __future__ import annotations

import contextlib
import os
import stat
import struct
from collections.abc import Iterator
from contextvars import ContextVar
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from gp2.errors import SampleReadError

PFM_HEADERS = {b"PF": 3, b"Pf": 1}
REDUCED_COLOR_FLAGS = {
    2: cv2.IMREAD_REDUCED_COLOR_2,
    4: cv2.IMREAD_REDUCED_COLOR_4,
    8: cv2.IMREAD_REDUCED_COLOR_8,
}
# Start-of-frame markers (SOF0..SOF15 minus DHT, JPG and DAC), which carry the frame size.
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
_JPEG_STANDALONE = frozenset(range(0xD0, 0xD8)) | {0x01}  # RSTn, TEM: no length field


def check_regular_file(path: str | Path) -> None:
    """Nothing when ``path`` is a regular file, a folder (opening one fails at once) or absent
    (the reader then says it is missing); a ``SampleReadError`` naming what else it is
    (symlinks followed): a read from a FIFO blocks until someone writes to it, one from a
    device may never end."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return
    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        kind = _FILE_KINDS.get(stat.S_IFMT(mode), "not a regular file")
        raise SampleReadError(
            path,
            f"is {kind}, not a regular file; a manifest may only name files (replace it "
            f"by the file, or re-run make_manifest.py)",
        )


_FILE_KINDS = {
    stat.S_IFIFO: "a FIFO (named pipe)",
    stat.S_IFCHR: "a character device",
    stat.S_IFBLK: "a block device",
    stat.S_IFSOCK: "a socket",
}


def _require_file(path: str | Path) -> Path:
    path = Path(path)
    check_regular_file(path)
    if not path.is_file():
        raise SampleReadError(path, "file does not exist")
    return path


def _imread(path: str | Path, flags: int) -> np.ndarray:
    path = _require_file(path)
    data = np.fromfile(str(path), dtype=np.uint8)
    image = cv2.imdecode(data, flags) if data.size else None
    if image is None:
        raise SampleReadError(path, "cannot be decoded as an image (corrupt or truncated?)")
    return image


# --- reduced decoding --------------------------------------------------------------------------


@dataclass(frozen=True)
class DecodeHint:
    """How much the transform after the read can shrink an image, so that a JPEG is decoded no
    finer than the transform keeps.

    The transform scales an ``H x W`` image by at most ``(shorter_side / min(H, W) if
    shorter_side else 1) * max_zoom`` (output pixels per source pixel). ``target_interp`` is how
    it resamples the target, which the maps of a reduced read follow (``reduce_maps``);
    ``factors`` are the reductions allowed.
    """

    shorter_side: int | None
    max_zoom: float
    target_interp: str = "nearest"
    # 1/8 keeps only the DC term, and its colour lands further from the original than full
    # decoding + INTER_AREA does (docs/results/loader.json, README "Data loading speed").
    factors: tuple[int, ...] = (2, 4)

    def factor(self, height: int, width: int) -> int:
        """The largest allowed ``r`` whose ``1/r`` grid still has at least as many pixels
        along the shorter side as the transform keeps; 1 when none has."""
        shorter = min(height, width)
        kept = (self.shorter_side if self.shorter_side else shorter) * self.max_zoom
        usable = [r for r in self.factors if r in REDUCED_COLOR_FLAGS and shorter // r >= kept]
        return max(usable, default=1)


@dataclass(frozen=True)
class Reduction:
    """An image read at ``1/factor`` of its ``full_size`` (rows, columns) on disk."""

    factor: int
    full_size: tuple[int, int]
    target_interp: str = "nearest"

    @property
    def size(self) -> tuple[int, int]:
        """The decoded grid: ``full_size // factor`` (a last partial block is dropped)."""
        return self.full_size[0] // self.factor, self.full_size[1] // self.factor


_DECODE_HINT: ContextVar[DecodeHint | None] = ContextVar("gp2_decode_hint", default=None)


@contextlib.contextmanager
def decode_hint(hint: DecodeHint | None) -> Iterator[None]:
    """Reads inside the block may plan reduced decoding with ``hint`` (None: full decoding)."""
    token = _DECODE_HINT.set(hint)
    try:
        yield
    finally:
        _DECODE_HINT.reset(token)


def jpeg_size(path: str | Path) -> tuple[int, int] | None:
    """``(height, width)`` from a JPEG's frame header; None for anything else (or a file too
    broken to say, which the decoder then reports)."""
    try:
        check_regular_file(path)
        with open(path, "rb") as f:
            if f.read(2) != b"\xff\xd8":
                return None
            while True:
                byte = f.read(1)
                if byte != b"\xff":
                    return None
                code = f.read(1)
                while code == b"\xff":  # fill bytes before a marker
                    code = f.read(1)
                if not code or code[0] in (0xD9, 0xDA):  # end of image / scan before a frame
                    return None
                if code[0] in _JPEG_STANDALONE:
                    continue
                (length,) = struct.unpack(">H", f.read(2))
                if code[0] in _JPEG_SOF:
                    height, width = struct.unpack(">xHH", f.read(5))
                    return (height, width) if height and width else None
                f.seek(length - 2, 1)
    except (OSError, struct.error, SampleReadError):
        return None


def plan_reduction(path: str | Path, hint: DecodeHint | None = None) -> Reduction | None:
    """How to read the image at ``path`` under ``hint`` (default: the one :func:`decode_hint`
    holds): a :class:`Reduction` for a JPEG the transform will shrink 2x or more, else None."""
    hint = hint if hint is not None else _DECODE_HINT.get()
    if hint is None:
        return None
    size = jpeg_size(path)
    factor = hint.factor(*size) if size else 1
    return Reduction(factor, size, hint.target_interp) if factor > 1 else None


def full_size(image: np.ndarray, reduction: Reduction | None) -> tuple[int, int]:
    """The size of ``image`` on disk, for checking the full-resolution maps read beside it."""
    return reduction.full_size if reduction else (int(image.shape[0]), int(image.shape[1]))


# --- readers ------------------------------------------------------------------------------------


def _to_float_rgb(image: np.ndarray) -> np.ndarray:
    """BGR(A)/grey uint8 or uint16 -> float32 RGB in [0,1], one pass per channel.

    Written into a ``[3,H,W]`` buffer and returned as its ``[H,W,3]`` view, so the sample's
    channel-first image (``to_sample``) needs no second copy.
    """
    scale = np.float32(65535.0 if image.dtype == np.uint16 else 255.0)
    planes = [image] * 3 if image.ndim == 2 else cv2.split(image)[2::-1]  # B,G,R(,A) -> R,G,B
    out = np.empty((3, image.shape[0], image.shape[1]), np.float32)
    for plane, dst in zip(planes, out):
        np.divide(plane, scale, out=dst)
    return out.transpose(1, 2, 0)


def read_image_rgb(path: str | Path, reduction: Reduction | None = None) -> np.ndarray:
    """An 8- or 16-bit colour (or grey) image as float32 RGB ``[H,W,3]`` in [0,1]; with a
    ``reduction`` (:func:`plan_reduction`, JPEG only) at ``reduction.size``."""
    if reduction is None:
        return _to_float_rgb(_imread(path, cv2.IMREAD_UNCHANGED))
    # Pixels as stored, as in the full read: EXIF orientation would turn the image against its maps.
    flags = REDUCED_COLOR_FLAGS[reduction.factor] | cv2.IMREAD_IGNORE_ORIENTATION
    image = _imread(path, flags)
    height, width = reduction.size
    if image.shape[0] < height or image.shape[1] < width:
        raise SampleReadError(
            path, f"decoded {image.shape[:2]}, expected at least {(height, width)}"
        )
    return _to_float_rgb(image[:height, :width])


def read_png_uint16(path: str | Path) -> np.ndarray:
    """A single-channel 16-bit PNG as ``uint16 [H,W]``; any other dtype is an error."""
    image = _imread(path, cv2.IMREAD_UNCHANGED)
    if image.dtype != np.uint16:
        raise SampleReadError(path, f"expected a 16-bit PNG, got dtype {image.dtype}")
    if image.ndim != 2:
        raise SampleReadError(path, f"expected one channel, got shape {image.shape}")
    return image


def read_png_uint8(path: str | Path, channels: int = 1) -> np.ndarray:
    """An 8-bit PNG/JPEG as ``uint8 [H,W]`` (``channels=1``) or ``[H,W,3]`` BGR->RGB.

    Decoded unchanged first, so a 16-bit file is an error rather than silently cut to 8 bits.
    """
    image = _imread(path, cv2.IMREAD_UNCHANGED)
    if image.dtype != np.uint8:
        raise SampleReadError(path, f"expected an 8-bit image, got dtype {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 4:
        image = image[:, :, :3]
    if channels == 1:
        return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.ndim == 2:
        return np.repeat(image[:, :, None], 3, axis=2)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def write_png_uint16(path: str | Path, values: np.ndarray) -> None:
    """Write ``uint16 [H,W]`` losslessly as a 16-bit PNG."""
    if values.dtype != np.uint16:
        raise ValueError(f"write_png_uint16 needs uint16 values, got {values.dtype}")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), values):
        raise OSError(f"could not write {path}")


def write_image_rgb(path: str | Path, image: np.ndarray) -> None:
    """Write float RGB in [0,1] (or uint8 RGB) as an 8-bit PNG/JPEG, by the file's suffix."""
    if image.dtype != np.uint8:
        image = (np.clip(image, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}")


def read_pfm(path: str | Path) -> np.ndarray:
    """A PFM file as float32 ``[H,W]`` or ``[H,W,3]``, top row first."""
    path = _require_file(path)
    with open(path, "rb") as f:
        kind = f.readline().strip()
        if kind not in PFM_HEADERS:
            raise SampleReadError(path, f"not a PFM file (header {kind!r})")
        try:
            width, height = (int(v) for v in f.readline().split())
            scale = float(f.readline().strip())
        except ValueError as err:
            raise SampleReadError(path, f"malformed PFM header: {err}") from None
        dtype = "<f4" if scale < 0 else ">f4"
        channels = PFM_HEADERS[kind]
        payload = f.read()
    expected = 4 * width * height * channels
    if len(payload) != expected:
        raise SampleReadError(path, f"truncated PFM: {len(payload)} of {expected} bytes")
    data = np.frombuffer(payload, dtype=dtype)
    shape = (height, width, channels) if channels == 3 else (height, width)
    # PFM stores the bottom row first.
    return np.ascontiguousarray(np.flipud(data.reshape(shape))).astype(np.float32)


def write_pfm(path: str | Path, values: np.ndarray) -> None:
    """Write float32 ``[H,W]`` or ``[H,W,3]`` as little-endian PFM (lossless)."""
    values = np.asarray(values, dtype=np.float32)
    channels = 3 if values.ndim == 3 else 1
    kind = b"PF" if channels == 3 else b"Pf"
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        f.write(kind + b"\n" + f"{values.shape[1]} {values.shape[0]}\n".encode() + b"-1\n")
        f.write(np.flipud(values).astype("<f4").tobytes())


def read_npy(path: str | Path) -> np.ndarray:
    """A ``.npy`` array as stored (pickled objects refused); a truncated or foreign file is a
    ``SampleReadError`` naming it."""
    path = _require_file(path)
    try:
        return np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as err:
        raise SampleReadError(path, f"not a readable .npy array: {err}") from None
