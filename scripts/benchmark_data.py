"""Training-data throughput: 640x480 JPEG + 16-bit PNG inputs -> full train augmentation -> 384².

Writes a small dataset to a temporary folder (a DepthDataset subclass defined here, not
registered), then times ``build_train_loader`` for each ``--workers`` value and prints samples/s
in total and per worker (the main process counts as one worker for ``--workers 0``). The target
is >= 75 samples/s per worker, so that 8 workers feed Lite0-LRN at batch 24 on one GPU.

    python scripts/benchmark_data.py [--workers 0 2] [--batches 30] [--batch-size 8]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from gp2.data.base import DepthDataset
from gp2.data.io import read_image_rgb, read_png_uint16, write_image_rgb, write_png_uint16
from gp2.data.loader import build_train_loader
from gp2.data.manifest import write_manifest
from gp2.data.transforms import build_train_transform

HEIGHT, WIDTH = 480, 640


class BenchmarkDepth(DepthDataset):
    """JPEG image + 16-bit PNG depth in millimetres (0 = invalid), like DIML or TUM."""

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


def write_dataset(root: Path, num_images: int, seed: int = 0) -> Path:
    """Textured images (JPEG) and tilted-plane depths with holes (PNG, mm); returns manifest."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH].astype(np.float32)
    rows = []
    for i in tqdm(range(num_images), desc="writing inputs", leave=False):
        phase = rng.uniform(0, 6.3, 3)
        image = 0.5 + 0.25 * np.sin(u[..., None] / 23.0 + v[..., None] / 31.0 + phase)
        image += rng.normal(0, 0.05, (HEIGHT, WIDTH, 3))
        depth_m = 1.0 + 4.0 * (u / WIDTH) + 2.0 * (v / HEIGHT) * rng.uniform(0.5, 1.5)
        depth_mm = (depth_m * 1000.0).astype(np.uint16)
        depth_mm[rng.random((HEIGHT, WIDTH)) < 0.05] = 0
        write_image_rgb(root / f"rgb/{i:04d}.jpg", image.astype(np.float32))
        write_png_uint16(root / f"depth/{i:04d}.png", depth_mm)
        rows.append({"image": f"rgb/{i:04d}.jpg", "depth": f"depth/{i:04d}.png"})
    return write_manifest(
        root / "train.txt", BenchmarkDepth.name, "train", BenchmarkDepth.columns, rows
    )


def time_loader(dataset: DepthDataset, num_workers: int, batch_size: int, num_batches: int):
    """Samples/s of the loader after two warm-up batches (worker start-up excluded)."""
    batches = build_train_loader(
        [dataset],
        batch_size=batch_size,
        transform=build_train_transform(crop_size=(384, 384)),
        num_workers=num_workers,
        prefetch_factor=4,
    )
    for _ in range(2):
        next(batches)
    start = time.perf_counter()
    for _ in range(num_batches):
        batch = next(batches)
    elapsed = time.perf_counter() - start
    assert batch["image"].shape == (batch_size, 3, 384, 384)
    return num_batches * batch_size / elapsed


def time_stages(dataset: DepthDataset, num_samples: int) -> tuple[float, float]:
    """Milliseconds per sample for reading alone and for the augmentation alone."""
    transform = build_train_transform(crop_size=(384, 384))
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    samples = [dataset.get(i % len(dataset), rng) for i in range(num_samples)]
    read_ms = (time.perf_counter() - start) / num_samples * 1e3
    start = time.perf_counter()
    for sample in samples:
        transform(sample, rng)
    return read_ms, (time.perf_counter() - start) / num_samples * 1e3


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, nargs="+", default=[0, 2])
    parser.add_argument("--batches", type=int, default=30, help="timed batches per setting")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--images", type=int, default=48, help="distinct input files to write")
    args = parser.parse_args(argv)
    # One thread per worker, as in the loader's workers, so per-worker figures compare.
    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory(prefix="gp2_benchmark_data_") as tmp:
        manifest = write_dataset(Path(tmp), args.images)
        dataset = BenchmarkDepth(tmp, "train", manifest=manifest)
        read_ms, augment_ms = time_stages(dataset, 32)
        print(f"in-process: read {read_ms:.1f} ms/sample, augment {augment_ms:.1f} ms/sample")
        print(f"{'workers':>8} {'samples/s':>10} {'per worker':>11}")
        for num_workers in args.workers:
            rate = time_loader(dataset, num_workers, args.batch_size, args.batches)
            per_worker = rate / max(1, num_workers)
            print(f"{num_workers:>8} {rate:>10.1f} {per_worker:>11.1f}")


if __name__ == "__main__":
    main()
