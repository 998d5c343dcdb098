"""Speed of the procedural renderer and of stereo matching, per CPU core.

    python scripts/benchmark_synthetic.py [--seconds 3] [--sizes 128 384]

Prints scenes/s at each size (indoor, outdoor, any; stereo pairs), stereo-matching pairs/s, and
samples/s of the ``synthetic`` dataset (procedural, metric and stereo-UTSS). Rates use process
CPU time on one thread (``OMP_NUM_THREADS=1``, OpenCV single-threaded), so they read as "per
core"; wall-clock rates are shown beside them. The target is >= 100 scenes/s per core at 128².
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import cv2

from gp2.data import build_dataset
from gp2.data.stereo import disparity_from_stereo
from gp2.data.synthetic import render_scene, render_stereo


def measure(step: Callable[[int], object], seconds: float) -> tuple[float, float]:
    """(per-core rate, wall rate) of ``step(i)`` calls over about ``seconds`` of wall time."""
    step(0)  # warm caches and lazy imports
    cpu, wall, n = time.process_time(), time.perf_counter(), 0
    while time.perf_counter() - wall < seconds or n < 3:
        step(n + 1)
        n += 1
    return n / (time.process_time() - cpu), n / (time.perf_counter() - wall)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--seconds", type=float, default=3.0, help="per measurement")
    parser.add_argument("--sizes", type=int, nargs="+", default=[128, 384], help="scene sizes (px)")
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    rows = []
    for size in args.sizes:
        for kind in ("indoor", "outdoor", "any"):
            rate = measure(lambda i, k=kind, s=size: render_scene(i, s, s, k), args.seconds)
            rows.append((f"render_scene {kind}", size, "scenes", *rate))
        rate = measure(lambda i, s=size: render_stereo(i, s, s), args.seconds)
        rows.append(("render_stereo any", size, "pairs", *rate))
        pairs = [render_stereo(i, size, size) for i in range(4)]
        views = [(p["image"], p["right"]) for p in pairs]
        rate = measure(lambda i, v=views: disparity_from_stereo(*v[i % 4]), args.seconds)
        rows.append(("disparity_from_stereo", size, "pairs", *rate))
        for extra in ({}, {"supervision": "utss", "utss_source": "stereo"}):
            ds = build_dataset("synthetic", None, "train", num=10**6, size=(size, size), **extra)
            rate = measure(lambda i, d=ds: d[i], args.seconds)
            rows.append((f"dataset {extra.get('utss_source', 'metric')}", size, "samples", *rate))
    print(f"{'what':<24}{'size':>6}  {'per core /s':>12}  {'wall /s':>9}")
    for name, size, unit, per_core, wall in rows:
        print(f"{name:<24}{size:>5}²  {per_core:>8.1f} {unit:<7}{wall:>7.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
