"""The files of the data-loading benchmark (:mod:`gp2.bench.loader`): per dataset shape,
synthetic files at the dataset's real resolution, in its on-disk format and folder layout,
listed by the adapter's own ``scan`` where it has one.

Shapes (rows x columns): ``vga`` is the original benchmark (640x480 JPEG + 16-bit PNG in mm, a
DepthDataset defined here, no shorter-side resize); the others use the MiDaS-mix resize
(``resize_shorter: 384``, configs/base/midas_mix.yaml). MegaDepth 1600x1200 JPEG + h5 float
depth (v1 images are at most 1600 px); DIML indoor 1344x756 PNG + 16-bit mm PNG; Holopix50k
1280x720 JPEG pair + the cached npz disparity; ReDWeb 1024x768 and HR-WSI 1920x1080 JPEG +
8-bit PNG maps: both vary per image, and these sizes are assumptions (a typical web photo; full
HD for "high resolution"), not read from their releases. Images are 1/f-spectrum textures with
hard-edged patches (JPEG decode time depends on content), quality 95 as ``write_image_rgb``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import h5py
import numpy as np

from gp2.data.adapters.holopix50k import Holopix50k, cache_path
from gp2.data.base import DepthDataset
from gp2.data.build import build_dataset
from gp2.data.io import read_image_rgb, read_png_uint16, write_image_rgb, write_png_uint16
from gp2.data.manifest import write_manifest
from gp2.registry import DATASETS


@dataclass(frozen=True)
class Shape:
    """One dataset shape: the dataset it stands for, its image size, what its files are, and
    the training transform's shorter-side resize (None: crop only)."""

    dataset: str
    size: tuple[int, int]  # rows, columns
    files: str
    resize_shorter: int | None


SHAPES = {
    "vga": Shape("benchmark_data", (480, 640), "JPEG + 16-bit PNG (mm)", None),
    "megadepth": Shape("megadepth", (1200, 1600), "JPEG + h5 float32 depth", 384),
    "diml": Shape("diml_indoor", (756, 1344), "PNG + 16-bit PNG (mm)", 384),
    "holopix": Shape("holopix50k", (720, 1280), "JPEG pair + cached npz disparity", 384),
    "redweb": Shape("redweb", (768, 1024), "JPEG + 8-bit PNG", 384),
    "hrwsi": Shape("hrwsi", (1080, 1920), "JPEG + 8-bit PNG + 8-bit mask PNG", 384),
}


# --- synthetic content ----------------------------------------------------------------------------


class Textures:
    """Photo-like uint8 RGB images of one size: a 1/f-spectrum colour texture (made once, then
    shifted per image) under a random colour mix, with hard-edged patches."""

    def __init__(self, size: tuple[int, int], seed: int) -> None:
        rng = np.random.default_rng(seed)
        height, width = size
        fy, fx = np.fft.fftfreq(height)[:, None], np.fft.rfftfreq(width)[None, :]
        amplitude = 1.0 / np.maximum(np.hypot(fx, fy), 1.0 / max(size))
        planes = []
        for _ in range(3):
            spectrum = amplitude * (
                rng.normal(size=amplitude.shape) + 1j * rng.normal(size=amplitude.shape)
            )
            plane = np.fft.irfft2(spectrum, s=size)
            planes.append((plane - plane.mean()) / plane.std())
        self.base = np.stack(planes, axis=-1).astype(np.float32)
        self.rng = rng

    def image(self) -> np.ndarray:
        rng, (height, width) = self.rng, self.base.shape[:2]
        shifted = np.roll(self.base, (int(rng.integers(height)), int(rng.integers(width))), (0, 1))
        mix = np.eye(3) + rng.uniform(0.0, 0.6, (3, 3))
        image = 0.5 + 0.15 * (shifted @ (mix / np.abs(mix).sum(axis=0)).astype(np.float32))
        for _ in range(10):
            top, left = int(rng.integers(height - 16)), int(rng.integers(width - 16))
            rows, cols = int(rng.integers(8, height // 3)), int(rng.integers(8, width // 3))
            image[top : top + rows, left : left + cols] = rng.uniform(0.0, 1.0, 3)
        return (np.clip(image, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def scene_depth(rng: np.random.Generator, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Depth (m) of a tilted ground plane with a box in front, sky in the top fifth (invalid)
    and 2 % scattered holes; returns (depth, valid)."""
    height, width = size
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    depth = 2.0 + 6.0 * (1.0 - v / height) + 1.5 * u / width * rng.uniform(0.5, 1.5)
    top, left = int(rng.integers(height // 3, height // 2)), int(rng.integers(width // 2))
    depth[top : top + height // 3, left : left + width // 4] = rng.uniform(1.0, 2.0)
    valid = (v >= height // 5) & (rng.random(size) >= 0.02)
    return depth, valid


def _write_gray(path: Path, values: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), values):
        raise OSError(f"could not write {path}")


def _manifest_of(root: Path, name: str, rows: list[dict[str, str]] | None = None) -> Path:
    """The manifest of ``root``: the rows given, else what the adapter's own scan lists."""
    adapter = DATASETS.get(name)
    rows = adapter.scan(root, "train") if rows is None else rows
    return write_manifest(root / "train.txt", name, "train", adapter.columns, rows)


# --- one writer per shape: the dataset's layout and formats -----------------------------------


class BenchmarkDepth(DepthDataset):
    """The original benchmark's dataset: JPEG image + 16-bit PNG depth in mm (0 = invalid)."""

    name = "benchmark_data"
    supervision = "metric"
    columns = ("image", "depth")

    def read(self, row: dict[str, str]) -> dict:
        depth_mm = read_png_uint16(self.path(row, "depth"))
        return {
            "image": read_image_rgb(self.path(row, "image")),
            "target": depth_mm.astype(np.float32) / 1000.0,
            "mask": depth_mm > 0,
        }


def write_vga(root: Path, num: int, size: tuple[int, int]) -> DepthDataset:
    """The original content: sinusoid + noise images, tilted planes with 5 % holes."""
    rng = np.random.default_rng(0)
    height, width = size
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    rows = []
    for i in range(num):
        phase = rng.uniform(0, 6.3, 3)
        image = 0.5 + 0.25 * np.sin(u[..., None] / 23.0 + v[..., None] / 31.0 + phase)
        image += rng.normal(0, 0.05, (height, width, 3))
        depth_m = 1.0 + 4.0 * (u / width) + 2.0 * (v / height) * rng.uniform(0.5, 1.5)
        depth_mm = (depth_m * 1000.0).astype(np.uint16)
        depth_mm[rng.random((height, width)) < 0.05] = 0
        write_image_rgb(root / f"rgb/{i:04d}.jpg", image.astype(np.float32))
        write_png_uint16(root / f"depth/{i:04d}.png", depth_mm)
        rows.append({"image": f"rgb/{i:04d}.jpg", "depth": f"depth/{i:04d}.png"})
    manifest = write_manifest(root / "train.txt", BenchmarkDepth.name, "train",
                              BenchmarkDepth.columns, rows)  # fmt: skip
    return BenchmarkDepth(root, "train", manifest=manifest)


def write_megadepth(root: Path, num: int, size: tuple[int, int]) -> DepthDataset:
    """``<scene>/dense0/{imgs/*.jpg, depths/*.h5}``, depth in SfM units, 0 = none."""
    textures, rng = Textures(size, 1), np.random.default_rng(1)
    base = root / "0001" / "dense0"
    (base / "depths").mkdir(parents=True)
    for i in range(num):
        write_image_rgb(base / "imgs" / f"{i:04d}.jpg", textures.image())
        depth, valid = scene_depth(rng, size)
        with h5py.File(base / "depths" / f"{i:04d}.h5", "w") as f:
            f.create_dataset("depth", data=np.where(valid, depth * 3.7, 0.0).astype(np.float32))
    return build_dataset("megadepth", root, "train", manifest=_manifest_of(root, "megadepth"))


def write_diml(root: Path, num: int, size: tuple[int, int]) -> DepthDataset:
    """``train/HR/<NN. Scene>/{color/*_c.png, depth_filled/*_depth_filled.png}`` (mm)."""
    textures, rng = Textures(size, 2), np.random.default_rng(2)
    scene = root / "train" / "HR" / "01. Livingroom"
    for i in range(num):
        stem = f"in_{i + 1:02d}_160217_120000"
        write_image_rgb(scene / "color" / f"{stem}_c.png", textures.image())
        depth, valid = scene_depth(rng, size)
        depth_mm = np.where(valid, np.round(depth * 1000.0), 0).astype(np.uint16)
        write_png_uint16(scene / "depth_filled" / f"{stem}_depth_filled.png", depth_mm)
    return build_dataset("diml_indoor", root, "train", manifest=_manifest_of(root, "diml_indoor"))


def write_holopix(root: Path, num: int, size: tuple[int, int]) -> DepthDataset:
    """``Holopix50k/train/{left,right}/<id>_*.jpg`` and the cached disparity the scan leaves
    (written directly: the benchmark times training reads, not the one-off stereo pass)."""
    textures, rng = Textures(size, 3), np.random.default_rng(3)
    base, cache_dir, rows = root / "Holopix50k" / "train", root / "cache", []
    for i in range(num):
        pid = f"-Lbench{i:04d}"
        write_image_rgb(base / "left" / f"{pid}_left.jpg", textures.image())
        write_image_rgb(base / "right" / f"{pid}_right.jpg", textures.image())
        rel = {side: f"Holopix50k/train/{side}/{pid}_{side}.jpg" for side in ("left", "right")}
        depth, valid = scene_depth(rng, size)
        cache = cache_path(cache_dir, "train", rel["left"], Holopix50k.stereo_params)
        cache.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(cache, disparity=(40.0 / depth).astype(np.float32), valid=valid)
        rows.append(rel)
    manifest = _manifest_of(root, "holopix50k", rows)
    return build_dataset("holopix50k", root, "train", manifest=manifest, cache_dir=cache_dir)


def write_redweb(root: Path, num: int, size: tuple[int, int]) -> DepthDataset:
    """``ReDWeb_V1/{Imgs/*.jpg, RDs/*.png}``: 8-bit relative depth, 255 = sky."""
    textures, rng = Textures(size, 4), np.random.default_rng(4)
    for i in range(num):
        write_image_rgb(root / "ReDWeb_V1" / "Imgs" / f"{i:04d}.jpg", textures.image())
        depth, valid = scene_depth(rng, size)
        rd = np.where(valid, np.clip(depth * 25.0, 0, 254), 255).astype(np.uint8)
        _write_gray(root / "ReDWeb_V1" / "RDs" / f"{i:04d}.png", rd)
    return build_dataset("redweb", root, "train", manifest=_manifest_of(root, "redweb"))


def write_hrwsi(root: Path, num: int, size: tuple[int, int]) -> DepthDataset:
    """``HRWSI/train/{imgs/*.jpg, gts/*.png, valid_masks/*.png}``: 8-bit disparity, mask."""
    textures, rng = Textures(size, 5), np.random.default_rng(5)
    base = root / "HRWSI" / "train"
    for i in range(num):
        write_image_rgb(base / "imgs" / f"{i:05d}.jpg", textures.image())
        depth, valid = scene_depth(rng, size)
        _write_gray(base / "gts" / f"{i:05d}.png", np.clip(255.0 / depth, 0, 255).astype(np.uint8))
        _write_gray(base / "valid_masks" / f"{i:05d}.png", valid.astype(np.uint8) * 255)
    return build_dataset("hrwsi", root, "train", manifest=_manifest_of(root, "hrwsi"))


WRITERS: dict[str, Callable[[Path, int, tuple[int, int]], DepthDataset]] = {
    "vga": write_vga,
    "megadepth": write_megadepth,
    "diml": write_diml,
    "holopix": write_holopix,
    "redweb": write_redweb,
    "hrwsi": write_hrwsi,
}
