"""The timed runs of the preprocessing benchmark (:mod:`gp2.bench.preprocess`): synthetic
textured stereo pairs written in each dataset's on-disk format, each run through the library
path its script runs (``gp2.data.shards.run_shard``), with its CPU seconds, those of every other
process meanwhile, and where the workers' time went (:func:`timeline`).

- ``stereo_movies``: a full side-by-side MJPG video of 1920x1080 views (3840x1080 frames), one
  frame a second, SGBM over 128 disparities in [-64, 64) (about +-3 % of the width, what 3D
  films use; the script's default, a quarter of the width or 480 levels, matches 5.5x the cells);
- ``holopix50k``: 1280x720 JPEG pairs, with the adapter's own settings (what make_manifest.py
  runs: a quarter of the width, 320 levels).
"""

from __future__ import annotations

import os
import resource
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from gp2.data.adapters.holopix50k import Holopix50k
from gp2.data.io import write_image_rgb
from gp2.data.manifest import scan_job
from gp2.data.movies import FRAME_OPTIONS, movie_job, prepare_frame
from gp2.data.shards import Shard, run_shard

MOVIE_VIEW = (1080, 1920)  # height, width of each view
HOLOPIX_VIEW = (720, 1280)
MOVIE_STEREO = {"num_disparities": 128, "min_disparity": -64}
POOL_RUNS = ((1, 1), (2, 1))  # (workers, OpenCV threads per worker)
REFERENCE_RUN = (1, None)  # one process, OpenCV's own threads


def synthetic_pair(height: int, width: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A textured RGB pair: background at 8 px disparity, a central object at 24 px (kept by
    the paper's filter: nearly all pixels match and the range is 16 px)."""
    rng = np.random.default_rng(seed)
    texture = cv2.GaussianBlur(rng.uniform(0, 255, (height, width + 64, 3)), (0, 0), 1.5)
    left = texture[:, 32 : 32 + width].copy()
    right = texture[:, 40 : 40 + width].copy()  # right(x) = left(x + 8)
    rows, cols = slice(height // 4, 3 * height // 4), slice(width // 3, 2 * width // 3)
    left[rows, cols] = 255.0 - left[rows, cols]
    right[rows, cols.start - 24 : cols.stop - 24] = left[rows, cols]
    return left.astype(np.uint8), right.astype(np.uint8)


def write_movie(path: Path, frames: int) -> None:
    height, width = MOVIE_VIEW
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 1, (2 * width, height))
    if not writer.isOpened():
        raise OSError(f"cannot write {path} (no MJPG encoder in this OpenCV?)")
    for seed in range(frames):
        left, right = synthetic_pair(height, width, seed)
        writer.write(cv2.cvtColor(np.concatenate([left, right], axis=1), cv2.COLOR_RGB2BGR))
    writer.release()


def write_holopix(root: Path, pairs: int) -> None:
    base = root / "Holopix50k" / "train"
    for seed in range(pairs):
        left, right = synthetic_pair(*HOLOPIX_VIEW, seed)
        write_image_rgb(base / "left" / f"-bench{seed:05d}_left.jpg", left)
        write_image_rgb(base / "right" / f"-bench{seed:05d}_right.jpg", right)


def movie_run(
    folder: Path, out: Path, total: int, count: int, workers: int, threads: int | None
) -> dict:
    """Prepare the first ``count`` of the ``total`` frames of the benchmark's video."""
    video = folder / "film.avi"
    if not video.is_file():
        write_movie(video, total)
    defaults = {
        "split": "train",
        "layout": "sbs",
        "squeezed": False,
        "every_s": 1.0,
        "skip": 0.0,
        "max_width": None,
        "lr_threshold": 1.0,
        "min_valid": 0.8,
        "min_range": 8.0,
    }
    options = {key: {**defaults, **MOVIE_STEREO}[key] for key in FRAME_OPTIONS}
    job, tasks = movie_job([video], out, options)
    return run_first(job, tasks, prepare_frame, count, workers, threads, "movies")


def holopix_run(
    folder: Path, out: Path, total: int, count: int, workers: int, threads: int | None
) -> dict:
    """Scan the first ``count`` of the ``total`` pairs, from an empty disparity cache."""
    root = folder / "holopix"
    if not root.is_dir():
        write_holopix(root, total)
    os.environ["GP2_CACHE_DIR"] = str(out / "cache")
    job, tasks, work, _ = scan_job(Holopix50k, root, "train", out / "job")
    return run_first(job, tasks, work, count, workers, threads, "holopix")


class TimedWork:
    """``work`` that also appends each item's start, end (``perf_counter``, one clock for all
    processes here) and CPU seconds to ``<folder>/<pid>.txt``: where the workers' time went."""

    def __init__(self, work, folder: Path) -> None:
        self.work, self.folder = work, Path(folder)

    def __call__(self, payload):
        start, cpu = time.perf_counter(), time.process_time()
        result = self.work(payload)
        line = f"{start} {time.perf_counter()} {time.process_time() - cpu}\n"
        with open(self.folder / f"{os.getpid()}.txt", "a", encoding="utf-8") as handle:
            handle.write(line)
        return result


def _timeline_lines(path: Path) -> list[tuple[float, ...]]:
    return sorted(tuple(map(float, line.split())) for line in path.read_text().splitlines())


def timeline(folder: Path, start: float, end: float, workers: int) -> dict:
    """Where the ``workers`` slots' time between ``start`` and ``end`` went: items (their mean
    wall and CPU seconds), the wait for the first item (pool start, first payload), the tail
    (slots idle after their last item while another still runs) and the gaps between items."""
    items = {path.stem: _timeline_lines(path) for path in folder.glob("*.txt")}
    every = [item for per in items.values() for item in per]
    busy = sum(stop - begin for begin, stop, _ in every)
    first = min(begin for begin, _, _ in every) - start
    tail = sum(end - per[-1][1] for per in items.values()) + (workers - len(items)) * (end - start)
    return {
        "item_wall_s": round(busy / len(every), 3),
        "item_cpu_s": round(sum(cpu for _, _, cpu in every) / len(every), 3),
        "first_item_after_s": round(first, 3),
        "idle_slot_s": round(workers * (end - start) - busy, 2),
        "tail_slot_s": round(tail, 2),
    }


def run_first(job, tasks, work, count: int, workers: int, threads: int | None, name: str) -> dict:
    """Time one unsharded run of the job's first ``count`` items (pool start included)."""
    job = replace(job, items=job.items[:count])
    log = Path(job.folder) / "timeline"
    log.mkdir(parents=True, exist_ok=True)
    work = TimedWork(work, log)
    desc = f"{name} w{workers}"
    return timed(
        lambda: run_shard(job, Shard(), tasks, work, workers=workers, threads=threads, desc=desc),
        lambda start, end: timeline(log, start, end, workers),
    )


def busy_cpu_seconds() -> float:
    """CPU seconds all processes of this machine have used (``/proc/stat``; 0 elsewhere)."""
    stat = Path("/proc/stat")
    if not stat.is_file():
        return 0.0
    fields = [int(v) for v in stat.read_text().splitlines()[0].split()[1:]]
    idle = fields[3] + fields[4]  # idle + iowait
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def own_cpu_seconds() -> float:
    """CPU seconds of this process and its reaped children (the pool's workers)."""
    usage = [resource.getrusage(who) for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
    return sum(u.ru_utime + u.ru_stime for u in usage)


def timed(run, where) -> dict:
    """Wall time, frames/s, who used the CPUs meanwhile: this job (``cpu_s``) and every other
    process (``others_cpu_s``), which tells contention from a limit of the job itself, and
    ``where(start, end)``: where the workers' time went."""
    busy, own, start = busy_cpu_seconds(), own_cpu_seconds(), time.perf_counter()
    results = run()
    end = time.perf_counter()
    seconds = end - start
    own = own_cpu_seconds() - own
    others = max(0.0, busy_cpu_seconds() - busy - own)
    kept = sum(r.note == "kept" for r in results.values())
    return {
        "frames": len(results),
        "kept": kept,
        "seconds": round(seconds, 2),
        "frames_per_s": round(len(results) / seconds, 4),
        "cpu_s": round(own, 2),
        "cpu_s_per_frame": round(own / len(results), 3),
        "others_cpu_s": round(others, 2),
        **where(start, end),
    }


SHAPES = {
    "stereo_movies": (movie_run, "1920x1080 views (3840x1080 SBS MJPG)", MOVIE_STEREO, MOVIE_VIEW),
    "holopix50k": (
        holopix_run,
        "1280x720 JPEG pairs",
        {"num_disparities": 320, "min_disparity": 0},
        HOLOPIX_VIEW,
    ),
}
