"""File readers shared by the adapters; each failure names the file.

Images come back as float32 ``[H,W,3]`` RGB in [0,1]; depth-like maps as float32 ``[H,W]``.
A 16-bit PNG can only be read through :func:`read_png_uint16`, which asserts the dtype, so that a
16-bit depth map is never silently read as 8-bit.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

PFM_HEADERS = {b"PF": 3, b"Pf": 1}


class SampleReadError(RuntimeError):
    """A file of a sample could not be read or decoded; the message names the file."""

    def __init__(self, path: str | Path, reason: str) -> None:
        super().__init__(f"{path}: {reason}")
        self.path = Path(path)
        self.reason = reason


def _require_file(path: str | Path) -> Path:
    path = Path(path)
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


def read_image_rgb(path: str | Path) -> np.ndarray:
    """An 8- or 16-bit colour (or grey) image as float32 RGB ``[H,W,3]`` in [0,1]."""
    image = _imread(path, cv2.IMREAD_UNCHANGED)
    scale = 65535.0 if image.dtype == np.uint16 else 255.0
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    elif image.shape[2] == 4:
        image = image[:, :, :3]
    rgb = cv2.cvtColor(image, cv2.COLOR_BGR2RGB) if image.shape[2] == 3 else image
    return (rgb.astype(np.float32) / scale).clip(0.0, 1.0)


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
