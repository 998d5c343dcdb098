"""3D Ken Burns (training, metric): rendered views with EXR depth and a per-sample FoV.

Layout as extracted from ``<scene>-<mode>.zip`` and ``<scene>-<mode>-depth.zip``
(docs/design.md §10)::

    <root>/<scene>-<mode>/<%05d>-<view>-image.png          view in tl, tr, bl, br
    <root>/<scene>-<mode>/<%05d>-meta.json                  {"fltFov": degrees, ...}
    <root>/<scene>-<mode>-depth/<%05d>-<view>-depth.exr     one float channel

Depth is planar z in millimetres (as the author's own ``depth_to_points`` and the public
preprocessors use it; the author notes each environment's scale is arbitrary, so "metric" is
nominal), divided by 1000 here. Sky is stored as a huge value: depths above ``sky_depth_mm``
(20000, as CUT3R) are masked. Intrinsics: ``f = (max(W,H)/2) / tan(fov/2)``, principal point at
the centre, ``(W-1)/2`` in 0-based pixel centres. No official split: all samples are ``train``.

The EXR decoder below handles uncompressed, ZIPS and ZIP scanline files (float or half); other
compressions need the optional ``OpenEXR`` package (``pip install OpenEXR``), used when present.
"""

from __future__ import annotations

import json
import math
import struct
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from gp2.data.adapters.megadepth import reading
from gp2.data.base import DepthDataset, RawSample
from gp2.data.io import read_image_rgb
from gp2.errors import SampleReadError
from gp2.registry import DATASETS
from gp2.structures import Supervision, TargetKind

EXR_MAGIC = 20000630
EXR_LINES_PER_CHUNK = {0: 1, 2: 1, 3: 16}  # compression id -> scanlines per chunk
EXR_DTYPES = {0: np.dtype("<u4"), 1: np.dtype("<f2"), 2: np.dtype("<f4")}
VIEWS = ("tl", "tr", "bl", "br")
MM_PER_M = 1000.0


def _exr_header(data: bytes) -> tuple[dict[str, tuple[str, bytes]], int]:
    """EXR header attributes (name -> (type, raw value)) and the offset just past them."""
    magic, version = struct.unpack_from("<ii", data, 0)
    if magic != EXR_MAGIC:
        raise ValueError("not an OpenEXR file (bad magic number)")
    if version & (0x200 | 0x800 | 0x1000):
        raise ValueError("tiled, deep or multi-part EXR files are not supported")
    attributes, pos = {}, 8
    while data[pos] != 0:
        name_end = data.index(b"\0", pos)
        type_end = data.index(b"\0", name_end + 1)
        (size,) = struct.unpack_from("<i", data, type_end + 1)
        value_start = type_end + 5
        name, kind = data[pos:name_end].decode(), data[name_end + 1 : type_end].decode()
        attributes[name] = (kind, data[value_start : value_start + size])
        pos = value_start + size
    return attributes, pos + 1


def _exr_channels(raw: bytes) -> list[tuple[str, int]]:
    channels, pos = [], 0
    while raw[pos] != 0:
        end = raw.index(b"\0", pos)
        pixel_type, _, _, x_sampling, y_sampling = struct.unpack_from("<iB3sii", raw, end + 1)
        if (x_sampling, y_sampling) != (1, 1):
            raise ValueError("sub-sampled EXR channels are not supported")
        channels.append((raw[pos:end].decode(), pixel_type))
        pos = end + 17
    return channels


def _unzip_exr_chunk(packed: bytes, expected: int) -> bytes:
    if len(packed) == expected:  # EXR stores a chunk raw when compression does not help
        return packed
    t = _undo_predictor(np.frombuffer(zlib.decompress(packed), dtype=np.uint8))
    if t.size != expected:
        raise ValueError(f"EXR chunk inflates to {t.size} bytes, expected {expected}")
    half = (t.size + 1) // 2
    out = np.empty_like(t)
    out[0::2], out[1::2] = t[:half], t[half:]
    return out.tobytes()


def _undo_predictor(t: np.ndarray) -> np.ndarray:
    """Inverse of OpenEXR's byte predictor: ``t[i] = t[i-1] + t[i] - 128`` (mod 256)."""
    deltas = t.astype(np.int64) - 128
    deltas[0] = t[0]
    return (np.cumsum(deltas) % 256).astype(np.uint8)


def decode_exr(data: bytes) -> np.ndarray:
    """First channel of a scanline EXR file as float32 [H,W] (top row first)."""
    attributes, pos = _exr_header(data)
    compression = attributes["compression"][1][0]
    if compression not in EXR_LINES_PER_CHUNK:
        raise ValueError(f"EXR compression {compression} needs the OpenEXR package")
    x0, y0, x1, y1 = struct.unpack("<iiii", attributes["dataWindow"][1])
    width, height = x1 - x0 + 1, y1 - y0 + 1
    channels = sorted(_exr_channels(attributes["channels"][1]))
    lines = EXR_LINES_PER_CHUNK[compression]
    num_chunks = -(-height // lines)
    offsets = np.frombuffer(data, dtype="<u8", count=num_chunks, offset=pos)
    line_bytes = sum(EXR_DTYPES[t].itemsize for _, t in channels) * width
    first = np.empty((height, width), dtype=np.float32)
    for offset in offsets:
        y, size = struct.unpack_from("<ii", data, int(offset))
        rows = min(lines, y1 - y + 1)
        packed = data[int(offset) + 8 : int(offset) + 8 + size]
        if len(packed) != size:
            raise ValueError("truncated EXR chunk")
        chunk = packed if compression == 0 else _unzip_exr_chunk(packed, rows * line_bytes)
        dtype = EXR_DTYPES[channels[0][1]]
        for r in range(rows):
            start = r * line_bytes  # channels are stored one after another within a line
            values = np.frombuffer(chunk, dtype=dtype, count=width, offset=start)
            first[y - y0 + r] = values.astype(np.float32)
    return first


def read_exr_depth(path: str | Path) -> np.ndarray:
    """A single-channel EXR depth map as float32 [H,W]; failures name the file."""
    path = Path(path)
    if not path.is_file():
        raise SampleReadError(path, "file does not exist")
    with reading(path):
        try:
            return decode_exr(path.read_bytes())
        except (struct.error, IndexError, zlib.error) as err:
            raise SampleReadError(path, f"corrupt or truncated EXR: {err}") from err
        except ValueError as err:
            if "OpenEXR package" not in str(err):
                raise
            return _read_exr_with_openexr(path)


def _read_exr_with_openexr(path: Path) -> np.ndarray:
    try:
        import OpenEXR  # optional extra
    except ImportError:
        raise SampleReadError(path, "compressed EXR: pip install OpenEXR to read it") from None
    channel = next(iter(OpenEXR.File(str(path)).channels().values()))
    pixels = np.asarray(channel.pixels, dtype=np.float32)
    return pixels if pixels.ndim == 2 else pixels[..., 0]


def intrinsics_from_fov_deg(fov_deg: float, width: int, height: int) -> np.ndarray:
    """K [3,3] for the 3D Ken Burns camera: FoV over the larger side, centred, square pixels."""
    focal = (max(width, height) / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
    return np.array(
        [[focal, 0.0, (width - 1) / 2.0], [0.0, focal, (height - 1) / 2.0], [0.0, 0.0, 1.0]],
        dtype=np.float32,
    )


@DATASETS.register("kenburns3d")
class KenBurns3D(DepthDataset):
    """3D Ken Burns views; target = z-depth in metres (nominal), with FoV intrinsics."""

    name = "kenburns3d"
    supervision = Supervision.METRIC
    target_kind = TargetKind.DEPTH
    columns = ("image", "depth", "meta")

    def __init__(self, *args: Any, sky_depth_mm: float = 20000.0, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.sky_depth_mm = sky_depth_mm

    def read(self, row: dict[str, str]) -> RawSample:
        depth_path = self.path(row, "depth")
        depth_mm = read_exr_depth(depth_path)
        image = read_image_rgb(self.path(row, "image"))
        if depth_mm.shape != image.shape[:2]:
            raise SampleReadError(depth_path, f"depth {depth_mm.shape} != image {image.shape}")
        meta_path = self.path(row, "meta")
        with reading(meta_path):
            fov_deg = float(json.loads(meta_path.read_text())["fltFov"])
        mask = np.isfinite(depth_mm) & (depth_mm > 0) & (depth_mm <= self.sky_depth_mm)
        return {
            "image": image,
            "target": depth_mm / MM_PER_M,
            "mask": mask,
            "intrinsics": intrinsics_from_fov_deg(fov_deg, image.shape[1], image.shape[0]),
        }

    @classmethod
    def scan(cls, root: Path, split: str) -> list[dict[str, str]]:
        if split != "train":
            raise ValueError(f"3D Ken Burns has no official split; use 'train', got {split!r}")
        root = Path(root)
        rows = []
        for folder in sorted(p for p in root.iterdir() if p.is_dir()):
            depth_folder = root / f"{folder.name}-depth"
            if folder.name.endswith("-depth") or not depth_folder.is_dir():
                continue
            for image in sorted(folder.glob("*-image.png")):
                index, view = image.name.split("-")[:2]
                depth = depth_folder / f"{index}-{view}-depth.exr"
                meta = folder / f"{index}-meta.json"
                if view in VIEWS and depth.is_file() and meta.is_file():
                    paths = {"image": image, "depth": depth, "meta": meta}
                    rows.append({k: p.relative_to(root).as_posix() for k, p in paths.items()})
        return rows
