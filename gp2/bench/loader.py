"""Training-data throughput per dataset shape: real adapters, real train transform, 384² crops;
the JSON it writes (``docs/results/loader.json``) and the tables made of it.

Each shape (:data:`gp2.bench.loader_files.SHAPES`) writes synthetic files at its dataset's real
resolution and in its on-disk format into a temporary folder, reads them through the registered
adapter and ``build_train_loader`` with ``build_train_transform`` and measures samples/s
in-process and per worker with 2 workers (the main process counts as one worker for 0 workers),
the workers' batches in reused shared memory (the loader's default, ``gp2.data.batch_pool``) and
in fresh shared memory (torch's way), all in one run. Where reduced JPEG decoding applies
(``reduced_decode``, see ``gp2.data.io``), the same shape is also timed with it off, and the
difference of the reduced decode from full decoding + INTER_AREA is measured on a fresh image of
that size against its uncompressed original. Each setting also gets the CPU time of every step
of a sample (:func:`time_steps`), measured after the loaders.
"""

from __future__ import annotations

import contextlib
import pickle
import resource
import tempfile
import time
from collections.abc import Iterator, Mapping, Sequence
from datetime import datetime, timezone
from multiprocessing.reduction import ForkingPickler
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from tqdm import tqdm

from gp2.bench.loader_files import SHAPES, WRITERS, Textures
from gp2.bench.machine import header, loadavg, read_machine
from gp2.data.batch_pool import BatchPool, acting_as_worker
from gp2.data.collate import collate
from gp2.data.io import (
    REDUCED_COLOR_FLAGS,
    Reduction,
    decode_hint,
    plan_reduction,
    read_image_rgb,
    write_image_rgb,
)
from gp2.data.loader import build_train_loader
from gp2.data.transforms import build_train_transform, check_sample
from gp2.tables import TABLES, fmt, load_results, markdown_table

SCRIPT = "benchmark_data.py"
CROP = (384, 384)
FIDELITY_SLACK = 1.1  # reduced decode kept if <= 1.1x the full path's error vs the original
TARGET_PER_WORKER = 75.0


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


def measure(
    dataset, transform, workers: Sequence[int], batch_size: int, batches: int
) -> dict[str, object]:
    """Stage times in-process, loader samples/s for each of ``workers``, then the CPU time of
    each step (after the loaders, which so run in the same state of this process as before
    the steps were measured)."""
    stages = time_stages(dataset, transform, 4 * batch_size, batch_size)
    rates = {}
    for num_workers in workers:
        for reuse in (True, False) if num_workers else (True,):
            rate, per_cpu_second, faults = time_loader(
                dataset, transform, num_workers, batch_size, batches, reuse
            )
            rates[str(num_workers) + ("" if reuse else " fresh")] = {
                "total": rate,
                "per_worker": rate / max(1, num_workers),
                "per_worker_cpu_second": per_cpu_second,
                "minor_faults_per_sample": faults,
            }
    steps = time_steps(dataset, transform, 4 * batch_size, batch_size)
    return {
        "stages_ms": stages,
        "steps_cpu_ms": steps,
        "samples_per_s": rates,
        "loadavg": (loadavg() or [None])[0],
    }


def run_shape(
    name: str, folder: Path, images: int, workers: Sequence[int], batch_size: int, batches: int
) -> dict[str, object]:
    """Write the shape's ``images`` files, then time it with reduced decoding on and, where it
    applies, off; with the reduced decode's error where it applies."""
    shape = SHAPES[name]
    root = folder / name
    root.mkdir()
    dataset = WRITERS[name](root, images, shape.size)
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
        result["modes"][mode] = measure(dataset, transform, workers, batch_size, batches)
        tqdm.write("\n".join(shape_lines(name, mode, result)))
    if result["decode_factor"] > 1:
        result["reduction_error"] = reduction_error(folder, shape.size)
    return result


def shape_lines(name: str, mode: str, result: Mapping[str, Any]) -> list[str]:
    """One measured setting of a shape as the two lines the benchmark prints."""
    measured = result["modes"][mode]
    stages = " ".join(f"{k} {v:.1f}" for k, v in measured["stages_ms"].items())
    rates = " | ".join(
        f"{n} workers: {r['total']:.1f} total, {r['per_worker']:.1f}/worker"
        + (f", {r['per_worker_cpu_second']:.1f}/CPU-s" if r["per_worker_cpu_second"] else "")
        for n, r in measured["samples_per_s"].items()
    )
    size = "x".join(str(v) for v in result["size"][::-1])
    steps = ", ".join(f"{k} {v:.2f}" for k, v in measured["steps_cpu_ms"].items())
    return [
        f"{name:>10} {size:>9} 1/{result['decode_factor']} {mode:<14} "
        f"ms/sample: {stages} | {rates}",
        f"{'':>10} CPU ms/sample: {steps} (sum {sum(measured['steps_cpu_ms'].values()):.1f})",
    ]


def loader_report(
    shapes: Sequence[str],
    argv: Sequence[str],
    workers: Sequence[int] = (0, 2),
    batch_size: int = 8,
    batches: int = 20,
    images: int = 16,
) -> dict[str, Any]:
    """The loader JSON of one run over ``shapes`` (``argv`` as typed): header, wall seconds,
    settings, and each shape's figures. One thread per worker (OpenCV and torch), as in the
    loader's workers, so the per-worker figures compare."""
    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    started = datetime.now(timezone.utc)
    with tempfile.TemporaryDirectory(prefix="gp2_benchmark_data_") as tmp:
        results = {
            name: run_shape(name, Path(tmp), images, workers, batch_size, batches)
            for name in tqdm(shapes, desc="shapes")
        }
    return {
        **header(SCRIPT, argv),
        "seconds": round((datetime.now(timezone.utc) - started).total_seconds(), 1),
        "settings": {
            "crop": list(CROP),
            "batch_size": batch_size,
            "batches": batches,
            "images": images,
            "threads_per_worker": 1,
        },  # fmt: skip
        "fidelity_slack": FIDELITY_SLACK,
        "target_per_worker": TARGET_PER_WORKER,
        "shapes": results,
    }


# --- tables: throughput per dataset shape ------------------------------------------------------


def _loader_resize(shape: Mapping[str, Any], crop: Sequence[int]) -> str:
    crop_text = "×".join(str(v) for v in crop)
    shorter = shape.get("resize_shorter")
    return f"shorter {shorter} → {crop_text}" if shorter else f"crop {crop_text}"


@TABLES.register("loader")
def loader_table(results_dir: Path) -> str:
    """Samples/s per dataset shape, in-process and per worker, with reduced JPEG decoding on
    (the default) and, where it applies, off; per-sample stage times in-process."""
    return loader_run(results_dir, "loader.json")


def _loader_rate_header(key: str) -> str:
    """``"0"`` -> in-process; ``"2"`` -> 2 workers (reused shared memory); ``"2 fresh"``."""
    if key == "0":
        return "in-process"
    workers, _, fresh = key.partition(" ")
    return f"per worker ({workers} workers{', fresh shared memory' if fresh else ''})"


def loader_run(results_dir: Path, name: str) -> str:
    """The :func:`loader_table` of the benchmark run in ``name``."""
    data = load_results(results_dir, name)
    crop, rows, workers = data["settings"]["crop"], [], None
    for name, shape in data["shapes"].items():
        for mode, measured in shape["modes"].items():
            rates = measured["samples_per_s"]
            workers = workers or list(rates)
            factor = shape["decode_factor"] if mode == "reduced_decode" else 1
            stages = measured["stages_ms"]
            rows.append([
                name,
                shape["files"],
                "×".join(str(v) for v in shape["size"][::-1]),
                _loader_resize(shape, crop),
                f"1/{factor}" if factor > 1 else "full",
                *(fmt(rates[n]["total" if n == "0" else "per_worker"], 1) for n in workers),
                fmt(rates.get("0", {}).get("per_worker_cpu_second"), 1),
                " / ".join(fmt(stages[k], 1) for k in ("read", "transform", "collate")),
                fmt(measured["loadavg"], 1),
            ])  # fmt: skip
    header = ["shape", "files", "W×H", "transform", "JPEG decode",
              *(_loader_rate_header(n) for n in workers or []),
              "in-process per CPU-second",
              "ms read / transform / collate", "load avg"]  # fmt: skip
    machine = read_machine(data)
    note = (
        f"\nsamples/s (wall clock; per CPU-second: samples over this process's CPU time, what a "
        f"worker with a core of its own would deliver), batch {data['settings']['batch_size']}, "
        f"one thread per worker, load average of the machine at the end of each row; "
        f"`{data['command']}` on {data['date'][:10]}, {machine['cpu']} ({machine['cpu_count']} "
        f"cores), torch {machine['torch']}, OpenCV {machine['opencv']}.\n"
    )
    return markdown_table(header, rows) + note


@TABLES.register("loader_decode_error")
def loader_decode_error_table(results_dir: Path) -> str:
    """The reduced JPEG decode against full decoding + INTER_AREA on the same grid, and both
    against the uncompressed original (8-bit levels), per shape and factor."""
    data = load_results(results_dir, "loader.json")
    rows = []
    for name, shape in data["shapes"].items():
        for factor, e in shape.get("reduction_error", {}).items():
            rows.append([
                name,
                f"1/{factor}",
                fmt(e["mad_vs_full"], 2),
                fmt(e["max_vs_full"], 0),
                fmt(e["psnr_vs_full_db"], 1),
                fmt(e["mad_full_vs_original"], 2),
                fmt(e["mad_reduced_vs_original"], 2),
                "yes" if e["kept"] else "no",
            ])  # fmt: skip
    header = ["shape", "decode", "mean abs diff vs full+area", "max", "PSNR (dB)",
              "full+area vs original", "reduced vs original",
              f"kept (≤ {data['fidelity_slack']}× full's error)"]  # fmt: skip
    return markdown_table(header, rows)


# --- tables: where a training sample's time goes, per dataset shape ----------------------------

_LOADER_STEPS = ("image to float", "read, rest", "sample", "check_sample", "RandomScaleCrop",
                 "HFlip", "ColorJitter", "collate")  # fmt: skip


@TABLES.register("loader_steps")
def loader_steps_table(results_dir: Path) -> str:
    """CPU milliseconds per sample of each step (``time_steps`` of the benchmark), their sum
    in-process, the in-process loader's CPU time per sample and its page faults, and the
    collate a worker does instead (into fresh or reused shared memory)."""
    data = load_results(results_dir, "loader.json")
    rows = []
    for name, shape in data["shapes"].items():
        for mode, measured in shape["modes"].items():
            steps = measured.get("steps_cpu_ms")
            if steps is None:
                continue
            decodes = {k[len("decode ") :]: v for k, v in steps.items() if k.startswith("decode ")}
            in_process = measured["samples_per_s"].get("0", {})
            per_cpu = in_process.get("per_worker_cpu_second")
            factor = shape["decode_factor"] if mode == "reduced_decode" else 1
            rows.append([
                name,
                f"1/{factor}" if factor > 1 else "full",
                " + ".join(f"{kind} {fmt(ms, 1)}" for kind, ms in decodes.items()),
                *(fmt(steps.get(key), 2) for key in _LOADER_STEPS),
                fmt(sum(decodes.values()) + sum(steps.get(k, 0.0) for k in _LOADER_STEPS), 1),
                fmt(1e3 / per_cpu if per_cpu else None, 1),
                fmt(in_process.get("minor_faults_per_sample"), 0),
                fmt(steps.get("collate, shared memory"), 2),
                fmt(steps.get("collate, reused shared memory"), 2),
            ])  # fmt: skip
    header = ["shape", "JPEG decode", "decode", *_LOADER_STEPS, "sum",
              "in-process loader CPU ms", "its page faults", "collate in a worker, fresh",
              "collate in a worker, reused"]  # fmt: skip
    return markdown_table(header, rows)
