"""Training-data throughput per dataset shape: real adapters, real train transform, 384² crops.

Each ``--shape`` writes synthetic files at its dataset's real resolution and in its on-disk format
into a temporary folder (the real layout, listed by the adapter's own ``scan`` where it has one),
reads them through the registered adapter and ``build_train_loader`` with
``build_train_transform`` and prints samples/s in-process and per worker with 2 workers (the main
process counts as one worker for ``--workers 0``), the workers' batches in reused shared memory
(the loader's default, ``gp2.data.batch_pool``) and in fresh shared memory (torch's way), all in
one run. Where reduced JPEG decoding
applies (``reduced_decode``, see ``gp2.data.io``), the same shape is also timed with it off,
and the difference of the reduced decode from full decoding + INTER_AREA is measured on a fresh
image of that size against its uncompressed original. Each setting also gets the CPU time of
every step of a sample (``time_steps``: each decode by format, the float conversion, the rest of
the adapter's read, the sample construction, each transform step, collate in private, fresh
shared and reused shared memory), measured after the loaders.

    python scripts/benchmark_data.py --shape all --out docs/results/loader.json
    python scripts/benchmark_data.py --shape vga megadepth [--workers 0 2] [--batches 20]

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

import argparse
import contextlib
import json
import os
import pickle
import platform
import resource
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from datetime import datetime, timezone
from multiprocessing.reduction import ForkingPickler
from pathlib import Path

import cv2
import h5py
import numpy as np
import torch
from tqdm import tqdm

from gp2.data.adapters.holopix50k import Holopix50k, cache_path
from gp2.data.base import DepthDataset
from gp2.data.batch_pool import BatchPool, acting_as_worker
from gp2.data.build import build_dataset
from gp2.data.io import (
    REDUCED_COLOR_FLAGS,
    Reduction,
    decode_hint,
    plan_reduction,
    read_image_rgb,
    read_png_uint16,
    write_image_rgb,
    write_png_uint16,
)
from gp2.data.loader import build_train_loader
from gp2.data.manifest import write_manifest
from gp2.data.transforms import build_train_transform, check_sample, collate
from gp2.fileio import write_text_atomic
from gp2.registry import DATASETS

CROP = (384, 384)
FIDELITY_SLACK = 1.1  # reduced decode kept if <= 1.1x the full path's error vs the original


@dataclass(frozen=True)
class Shape:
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


# --- measurements -------------------------------------------------------------------------------


def time_loader(
    dataset, transform, num_workers: int, batch_size: int, num_batches: int, reuse: bool = True
):
    """Samples per wall-clock second of the loader after two warm-up batches (worker start-up
    excluded); in-process also samples per CPU second of this process: what a worker with a core
    of its own would deliver, which other work sharing the cores changes little, and this
    process's minor page faults per sample (fresh memory the kernel maps in: part of that CPU
    time, which falls as the heap settles). (Workers' CPU time is not comparable: they
    also fill the prefetch queue beyond the batches timed.) ``reuse``: workers write batches
    into reused shared memory (the loader's default) or fresh shared memory (torch's way)."""
    batches = build_train_loader(
        [dataset],
        batch_size=batch_size,
        transform=transform,
        num_workers=num_workers,
        prefetch_factor=4,
        reuse_shared_memory=reuse,
    )
    for _ in range(2):
        next(batches)
    faults_start = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    start, cpu_start = time.perf_counter(), time.process_time()
    for _ in range(num_batches):
        batch = next(batches)
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults_start
    assert batch["image"].shape == (batch_size, 3, *CROP)
    num_samples = num_batches * batch_size
    if num_workers:
        return num_samples / elapsed, None, None
    return num_samples / elapsed, num_samples / cpu, faults / num_samples


def time_stages(dataset, transform, num_samples: int, batch_size: int) -> dict[str, float]:
    """Milliseconds per sample of reading (adapter + to_sample), of the transform and of collate,
    in this process, reads under the transform's decode hint as in the loader."""
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    with decode_hint(transform.decode_hint):
        samples = [dataset.get(i % len(dataset), rng) for i in range(num_samples)]
    read = time.perf_counter() - start
    start = time.perf_counter()
    samples = [transform(sample, rng) for sample in samples]
    augment = time.perf_counter() - start
    start = time.perf_counter()
    for i in range(0, num_samples - batch_size + 1, batch_size):
        collate(samples[i : i + batch_size])
    gather = (time.perf_counter() - start) / (num_samples // batch_size) / batch_size
    to_ms = 1e3 / num_samples
    return {"read": read * to_ms, "transform": augment * to_ms, "collate": gather * 1e3}


_FORMATS = ((b"\xff\xd8", "JPEG"), (b"\x89PNG", "PNG"))


@contextlib.contextmanager
def timed_decodes() -> Iterator[dict[str, float]]:
    """CPU seconds of every ``cv2.imdecode`` the readers make inside the block, by format and
    decoded depth ("JPEG", "PNG 16-bit", ...), in the dict it yields."""
    original, totals = cv2.imdecode, {}

    def timed(data: np.ndarray, flags: int) -> np.ndarray | None:
        start = time.process_time()
        image = original(data, flags)
        elapsed = time.process_time() - start
        head = bytes(data[:4])
        kind = next((name for magic, name in _FORMATS if head.startswith(magic)), "other")
        if kind == "PNG" and image is not None:
            kind += f" {8 * image.dtype.itemsize}-bit"
        totals[kind] = totals.get(kind, 0.0) + elapsed
        return image

    cv2.imdecode = timed
    try:
        yield totals
    finally:
        cv2.imdecode = original


def time_steps(dataset, transform, num_samples: int, batch_size: int) -> dict[str, float]:
    """CPU milliseconds per sample of each step of making a training sample, in this process
    (CPU time: what other work on the cores changes least). ``decode <format>``: the readers'
    ``cv2.imdecode`` calls; ``image to float``: the rest of ``read_image_rgb`` on the image
    column; ``read, rest``: the rest of the adapter's ``read`` (other files such as h5/npz,
    map conversions, checks, paths); ``sample``: ``to_sample`` and the supervision served
    (``get`` minus ``read``); then the transform's ``check_sample`` and each of its steps;
    ``collate`` in private memory (in-process), into fresh shared memory (a worker, torch's
    way) and into reused shared memory (a worker of this loader: ``gp2.data.batch_pool``, its
    slot released after each batch as a consumer that drops batches does)."""
    cpu, steps = time.process_time, {}

    def add(key: str, seconds: float) -> None:
        steps[key] = steps.get(key, 0.0) + seconds

    samples = []
    with decode_hint(transform.decode_hint):
        for i in range(num_samples):
            row, rng = dataset.rows[i % len(dataset)], np.random.default_rng(i)
            image_path = dataset.path(row, dataset.columns[0])
            with timed_decodes() as decodes:
                start = cpu()
                read_image_rgb(image_path, plan_reduction(image_path))
                add("image to float", cpu() - start - sum(decodes.values()))
            with timed_decodes() as decodes:
                start = cpu()
                dataset.read(row)
                read = cpu() - start
            for kind, seconds in decodes.items():
                add(f"decode {kind}", seconds)
            add("read, rest", read - sum(decodes.values()))
            start = cpu()
            sample = dataset.get(i % len(dataset), rng)
            add("sample", cpu() - start - read)
            start = cpu()
            check_sample(sample)
            add("check_sample", cpu() - start)
            for step in transform.transforms:
                start = cpu()
                sample = step(sample, rng)
                add(type(step).__name__, cpu() - start)
            samples.append(sample)
    steps["read, rest"] -= steps["image to float"]
    num_batches = num_samples // batch_size
    batches = [samples[i * batch_size : (i + 1) * batch_size] for i in range(num_batches)]
    scale = num_samples / (num_batches * batch_size)
    for key, shared in (("collate", False), ("collate, shared memory", True)):
        start = cpu()
        for batch in batches:
            collate(batch, shared=shared)
        add(key, (cpu() - start) * scale)
    pool = BatchPool(1, capacity=2)
    with acting_as_worker(pool.worker(0)):
        pool.materialize(pickle.loads(ForkingPickler.dumps(collate(batches[0], shared=True))))
        for batch in batches:  # the slot made above, reused: what a worker does per batch
            start = cpu()
            sent = ForkingPickler.dumps(collate(batch, shared=True))
            add("collate, reused shared memory", (cpu() - start) * scale)
            pool.materialize(pickle.loads(sent))  # then dropped: the slot is released
    return {key: 1e3 * seconds / num_samples for key, seconds in steps.items()}


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b) ** 2))
    return 10.0 * np.log10(255.0**2 / mse) if mse > 0 else float("inf")


def area_reduce(image: np.ndarray, reduction: Reduction) -> np.ndarray:
    """The source blocks a reduced decode keeps, INTER_AREA-shrunk to its grid (float32)."""
    height, width = reduction.size
    kept = np.ascontiguousarray(image[: height * reduction.factor, : width * reduction.factor])
    return cv2.resize(kept.astype(np.float32), (width, height), interpolation=cv2.INTER_AREA)


def reduction_error(folder: Path, size: tuple[int, int], seed: int = 7) -> dict[str, dict]:
    """Per factor: the reduced decode against full decode + INTER_AREA to the same grid (8-bit
    levels: mean and max |diff|, PSNR), and both against the uncompressed original (INTER_AREA),
    on a fresh image of ``size`` written as the benchmark writes its JPEGs."""
    original = Textures(size, seed).image()
    path = folder / f"error_{size[0]}x{size[1]}.jpg"
    write_image_rgb(path, original)
    full = read_image_rgb(path) * 255.0
    out = {}
    for factor in sorted(REDUCED_COLOR_FLAGS):
        reduction = Reduction(factor, size)
        reduced = read_image_rgb(path, reduction) * 255.0
        reference, truth = (area_reduce(x, reduction) for x in (full, original))
        diff = np.abs(reduced - reference)
        full_error = float(np.abs(reference - truth).mean())
        reduced_error = float(np.abs(reduced - truth).mean())
        out[str(factor)] = {
            "mad_vs_full": float(diff.mean()),
            "max_vs_full": float(diff.max()),
            "psnr_vs_full_db": _psnr(reduced, reference),
            "mad_full_vs_original": full_error,
            "mad_reduced_vs_original": reduced_error,
            "kept": reduced_error <= FIDELITY_SLACK * full_error,
        }
    return out


# --- the run ------------------------------------------------------------------------------------


def machine() -> dict[str, object]:
    """What the figures were measured on."""
    cpu = platform.processor() or "unknown CPU"
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(
                (ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), cpu
            )
    except OSError:
        pass
    return {
        "platform": platform.platform(),
        "cpu": cpu,
        "cpu_count": len(os.sched_getaffinity(0)),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "opencv": cv2.__version__,
        "numpy": np.__version__,
    }


def measure(dataset, transform, args: argparse.Namespace) -> dict[str, object]:
    """Stage times in-process, loader samples/s for each ``--workers``, then the CPU time of
    each step (after the loaders, which so run in the same state of this process as before
    the steps were measured)."""
    stages = time_stages(dataset, transform, 4 * args.batch_size, args.batch_size)
    rates = {}
    for num_workers in args.workers:
        for reuse in (True, False) if num_workers else (True,):
            rate, per_cpu_second, faults = time_loader(
                dataset, transform, num_workers, args.batch_size, args.batches, reuse
            )
            rates[str(num_workers) + ("" if reuse else " fresh")] = {
                "total": rate,
                "per_worker": rate / max(1, num_workers),
                "per_worker_cpu_second": per_cpu_second,
                "minor_faults_per_sample": faults,
            }
    steps = time_steps(dataset, transform, 4 * args.batch_size, args.batch_size)
    return {
        "stages_ms": stages,
        "steps_cpu_ms": steps,
        "samples_per_s": rates,
        "loadavg": os.getloadavg()[0],
    }


def run_shape(name: str, folder: Path, args: argparse.Namespace) -> dict[str, object]:
    """Write the shape's files, then time it with reduced decoding on and, where it applies,
    off; with the reduced decode's error where it applies."""
    shape = SHAPES[name]
    root = folder / name
    root.mkdir()
    dataset = WRITERS[name](root, args.images, shape.size)
    first_image = dataset.path(dataset.rows[0], dataset.columns[0])
    result: dict[str, object] = {
        "dataset": shape.dataset,
        "size": list(shape.size),
        "files": shape.files,
        "resize_shorter": shape.resize_shorter,
        "modes": {},
    }
    for reduced in (True, False):
        transform = build_train_transform(CROP, resize_shorter=shape.resize_shorter,
                                          reduced_decode=reduced)  # fmt: skip
        reduction = plan_reduction(first_image, transform.decode_hint)
        if reduced:
            result["decode_factor"] = reduction.factor if reduction else 1
        elif result["decode_factor"] == 1:
            break  # the option changes nothing for this shape
        mode = "reduced_decode" if reduced else "full_decode"
        result["modes"][mode] = measure(dataset, transform, args)
        report(name, mode, result)
    if result["decode_factor"] > 1:
        result["reduction_error"] = reduction_error(folder, shape.size)
    return result


def report(name: str, mode: str, result: dict) -> None:
    measured = result["modes"][mode]
    stages = " ".join(f"{k} {v:.1f}" for k, v in measured["stages_ms"].items())
    rates = " | ".join(
        f"{n} workers: {r['total']:.1f} total, {r['per_worker']:.1f}/worker"
        + (f", {r['per_worker_cpu_second']:.1f}/CPU-s" if r["per_worker_cpu_second"] else "")
        for n, r in measured["samples_per_s"].items()
    )
    size = "x".join(str(v) for v in result["size"][::-1])
    tqdm.write(f"{name:>10} {size:>9} 1/{result['decode_factor']} {mode:<14} "
               f"ms/sample: {stages} | {rates}")  # fmt: skip
    steps = ", ".join(f"{k} {v:.2f}" for k, v in measured["steps_cpu_ms"].items())
    tqdm.write(
        f"{'':>10} CPU ms/sample: {steps} (sum {sum(measured['steps_cpu_ms'].values()):.1f})"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shape", nargs="+", default=["vga"], choices=[*SHAPES, "all"])
    parser.add_argument("--workers", type=int, nargs="+", default=[0, 2])
    parser.add_argument("--batches", type=int, default=20, help="timed batches per setting")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--images", type=int, default=16, help="distinct input files per shape")
    parser.add_argument("--out", type=Path, help="write the figures as JSON here")
    args = parser.parse_args(argv)
    names = list(SHAPES) if "all" in args.shape else list(dict.fromkeys(args.shape))
    # One thread per worker, as in the loader's workers, so per-worker figures compare.
    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    started = datetime.now(timezone.utc)
    with tempfile.TemporaryDirectory(prefix="gp2_benchmark_data_") as tmp:
        shapes = {name: run_shape(name, Path(tmp), args) for name in tqdm(names, desc="shapes")}
    results = {
        "command": "python scripts/benchmark_data.py "
        + " ".join(sys.argv[1:] if argv is None else argv),
        "date": started.isoformat(timespec="seconds"),
        "seconds": round((datetime.now(timezone.utc) - started).total_seconds(), 1),
        "machine": machine(),
        "settings": {
            "crop": list(CROP),
            "batch_size": args.batch_size,
            "batches": args.batches,
            "images": args.images,
            "threads_per_worker": 1,
        },  # fmt: skip
        "fidelity_slack": FIDELITY_SLACK,
        "target_per_worker": 75.0,
        "shapes": shapes,
    }
    if args.out:
        write_text_atomic(args.out, json.dumps(results, indent=2) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
