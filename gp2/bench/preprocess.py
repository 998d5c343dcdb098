"""Frames/s of the stereo -> UTSS pass at 1 and 2 workers, at the datasets' real resolutions;
the JSON it writes (``docs/results/preprocess_scaling*.json``) and the tables made of it.

Two shapes (:data:`gp2.bench.preprocess_runs.SHAPES`: a stereo movie and Holopix50k pairs). Per
shape, in one run: first the ceiling the machine sets, the matching alone (two-way SGBM and the
check on an in-memory pair, no pool, no files) in 1 and in 2 concurrent processes; then 1 worker
and 2 workers with one OpenCV thread each (the pool's scaling: the target is 2 workers >= 1.8x
the frames/s of 1), alternated ABBA over ``rounds`` rounds so that the machine's other load hits
both alike, then 1 worker with OpenCV's own threads (the reference the pool replaces). Each run
does ``per_worker x workers`` frames, from a fresh output and cache folder, end to end (the
pool's start and the tail, where one worker has finished and the other not, included); it
records its CPU seconds, those of every other process meanwhile (what limits the ratio on a
shared machine), and where the workers' time went (each item's wall and CPU seconds, the wait
for the first item, slot time in no item). The ratio is reported over all rounds and per round
(its spread). Once per run, a pure-Python loop in 1 vs 2 processes shows whether the two CPUs
scale at all on work that stays in each core's caches.
"""

from __future__ import annotations

import functools
import multiprocessing
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from gp2.bench.machine import header, loadavg, read_machine
from gp2.bench.preprocess_runs import POOL_RUNS, REFERENCE_RUN, SHAPES, synthetic_pair
from gp2.data.shards import opencv_fork_guard
from gp2.data.stereo import disparity_from_stereo
from gp2.tables import TABLES, fmt, fmt_loadavg, load_results, markdown_table

SCRIPT = "benchmark_preprocess.py"
TARGET_RATIO = 1.8


def python_loop() -> int:
    """Pure interpreter arithmetic: a compute load whose data stays in each core's L1/L2."""
    total = 0
    for k in range(2_000_000):
        total += k * k % 7
    return total


def _kernel_child(kernel, calls: int, barrier, results) -> None:
    cv2.setNumThreads(1)
    kernel()  # warm: first-call allocations and page faults stay out of the timing
    barrier.wait()
    cpu, start = time.process_time(), time.perf_counter()
    for _ in range(calls):
        kernel()
    results.put((time.process_time() - cpu, time.perf_counter() - start))


def kernel_rate(kernel, processes: int, calls: int) -> dict:
    """Calls/s and CPU s per call of ``kernel`` run ``calls`` times in each of ``processes``
    forked processes that start timing together (no pool, no files)."""
    context = multiprocessing.get_context("fork")
    barrier, results = context.Barrier(processes), context.Queue()
    children = [context.Process(target=_kernel_child, args=(kernel, calls, barrier, results))
                for _ in range(processes)]  # fmt: skip
    with opencv_fork_guard():  # (see there: a fork can otherwise hang in cv2.setNumThreads)
        for child in children:
            child.start()
    figures = [results.get() for _ in children]
    for child in children:
        child.join()
    return {
        "calls_per_s": processes * calls / max(wall for _, wall in figures),
        "cpu_s_per_call": sum(cpu for cpu, _ in figures) / (processes * calls),
    }


def kernel_scaling(kernel, calls: int, rounds: int) -> dict:
    """The ceiling the machine sets: 2 concurrent processes of ``kernel`` vs 1, ABBA rounds."""
    rates: dict[int, list[dict]] = {1: [], 2: []}
    for processes in [n for r in range(rounds) for n in ((1, 2), (2, 1))[r % 2]]:
        rates[processes].append(kernel_rate(kernel, processes, calls))
    mean = {
        n: {key: float(np.mean([r[key] for r in rs])) for key in rs[0]} for n, rs in rates.items()
    }
    return {
        "calls": calls,
        "rounds": rounds,
        "cpu_s_per_call": [round(mean[n]["cpu_s_per_call"], 3) for n in (1, 2)],
        "ratio_2_vs_1": round(mean[2]["calls_per_s"] / mean[1]["calls_per_s"], 3),
        "round_ratios": [
            round(b["calls_per_s"] / a["calls_per_s"], 3)
            for a, b in zip(rates[1], rates[2], strict=True)
        ],
    }


def stereo_kernel(view: tuple[int, int], stereo: dict):
    """The pass's matching alone (two-way SGBM and the check) on an in-memory pair."""
    left, right = synthetic_pair(*view, seed=0)
    return partial(disparity_from_stereo, left, right, **stereo)


def schedule(rounds: int) -> list[tuple[int, int | None]]:
    """The runs of one shape: 1 and 2 workers alternated ABBA over ``rounds`` rounds (so that a
    change in the machine's other load hits both alike), then the reference once."""
    order = [POOL_RUNS if r % 2 == 0 else POOL_RUNS[::-1] for r in range(rounds)]
    return [run for pair in order for run in pair] + [REFERENCE_RUN]


def totals(runs: list[dict]) -> dict:
    """Frames/s over all runs of one setting, CPU s per frame, and other processes' cores."""
    frames, seconds = sum(r["frames"] for r in runs), sum(r["seconds"] for r in runs)
    return {
        "runs": len(runs),
        "frames": frames,
        "seconds": round(seconds, 2),
        "frames_per_s": round(frames / seconds, 4),
        "cpu_s_per_frame": round(sum(r["cpu_s"] for r in runs) / frames, 3),
        "others_cores": round(sum(r["others_cpu_s"] for r in runs) / seconds, 2),
    }


def shape_runs(shape: str, per_worker: int, rounds: int) -> list[dict]:
    """The schedule's runs of one shape, each from a fresh output folder."""
    run = SHAPES[shape][0]
    total = per_worker * max(w for w, _ in POOL_RUNS)
    runs = []
    with tempfile.TemporaryDirectory(prefix=f"gp2_bench_{shape}_") as tmp:
        for k, (workers, threads) in enumerate(schedule(rounds)):
            count = per_worker * workers
            figures = run(Path(tmp), Path(tmp) / f"run{k}", total, count, workers, threads)
            assert figures["frames"] == count, figures  # the run did what it says
            setting = {"workers": workers, "cv_threads": threads or cv2.getNumThreads()}
            runs.append({**setting, "pool": threads is not None, **figures})
            print(shape, runs[-1], flush=True)
    return runs


def shape_row(shape: str, runs: list[dict], kernel: dict) -> dict:
    """One shape's totals per setting, the 2-vs-1 ratio overall and per round, and the ceiling
    its matching kernel meets on this machine."""
    _, resolution, stereo, _ = SHAPES[shape]
    settings = {(w, t is not None): [] for w, t in (*POOL_RUNS, REFERENCE_RUN)}
    for r in runs:
        settings[(r["workers"], r["pool"])].append(r)
    singles, pairs = settings[(1, True)], settings[(2, True)]
    one, two = totals(singles), totals(pairs)
    ratio = two["frames_per_s"] / one["frames_per_s"]
    per_round = [b["frames_per_s"] / a["frames_per_s"] for a, b in zip(singles, pairs, strict=True)]
    return {
        "shape": shape,
        "resolution": resolution,
        "stereo": stereo,
        "one_worker": one,
        "two_workers": two,
        "reference": {
            **totals(settings[(1, False)]),
            "cv_threads": settings[(1, False)][0]["cv_threads"],
        },
        "ratio_2_vs_1": round(ratio, 3),
        "round_ratios": [round(r, 3) for r in per_round],
        "target": TARGET_RATIO,
        "meets_target": ratio >= TARGET_RATIO,
        "kernel": kernel,
        "runs": runs,
    }


def measure(per_worker: int, rounds: int, shapes: list[str], kernel_calls: int) -> list[dict]:
    rows = []
    for shape in shapes:
        _, _, stereo, view = SHAPES[shape]
        kernel = kernel_scaling(stereo_kernel(view, stereo), kernel_calls, rounds)
        print(shape, "kernel", kernel, flush=True)
        rows.append(shape_row(shape, shape_runs(shape, per_worker, rounds), kernel))
    return rows


def preprocess_report(
    argv: Sequence[str],
    per_worker: int = 6,
    rounds: int = 4,
    shapes: Sequence[str] = tuple(SHAPES),
    kernel_calls: int = 2,
) -> dict[str, Any]:
    """The preprocessing JSON of one run (``argv`` as typed): header, load averages, settings,
    the pure-Python ceiling and each shape's row."""
    load_before = loadavg()
    ceiling = kernel_scaling(python_loop, 10 * kernel_calls, rounds)
    print("python loop", ceiling, flush=True)
    rows = measure(per_worker, rounds, list(shapes), kernel_calls)
    return {
        **header(SCRIPT, argv),
        "loadavg_before": load_before,
        "loadavg_after": loadavg(),
        "per_worker": per_worker,
        "rounds": rounds,
        "compute_ceiling": ceiling,
        "shapes": rows,
    }


def verdict_lines(report: Mapping[str, Any]) -> list[str]:
    """Each shape's 2-vs-1 ratio against the target, one line each."""
    return [
        f"{row['shape']}: 2 workers = {row['ratio_2_vs_1']:.2f}x 1 worker "
        f"({'meets' if row['meets_target'] else 'misses'} the {row['target']}x target)"
        for row in report["shapes"]
    ]


# --- tables ------------------------------------------------------------------------------------


def _pair(runs: Sequence[Mapping[str, Any]], value: Callable[[Mapping[str, Any]], float]) -> str:
    return " → ".join(fmt(value(run), 2) for run in runs)


def _pool_runs(runs: Sequence[Mapping[str, Any]], workers: int) -> list[Mapping[str, Any]]:
    return [r for r in runs if r["workers"] == workers and r["pool"]]


def slot_shares(runs: Sequence[Mapping[str, Any]], workers: int = 2) -> dict[str, float]:
    """Where the ``workers``-worker runs' slot time (workers x wall) went: no item at all, the
    tail (a worker done, another on its last item), the wait for the first item, and the gaps
    between items (seconds per item)."""
    picked = _pool_runs(runs, workers)
    slot = sum(workers * r["seconds"] for r in picked)
    idle, tail = sum(r["idle_slot_s"] for r in picked), sum(r["tail_slot_s"] for r in picked)
    first = sum(workers * r["first_item_after_s"] for r in picked)
    gaps = (idle - tail - first) / sum(r["frames"] for r in picked)
    return {"idle": idle / slot, "tail": tail / slot, "first": first / slot, "gap_s": gaps}


def item_means(runs: Sequence[Mapping[str, Any]], workers: int) -> tuple[float, float]:
    """CPU seconds per item, and CPU seconds per wall second inside items (below 1: other
    processes took the core)."""
    picked = _pool_runs(runs, workers)
    cpu = sum(r["item_cpu_s"] * r["frames"] for r in picked)
    wall = sum(r["item_wall_s"] * r["frames"] for r in picked)
    return cpu / sum(r["frames"] for r in picked), cpu / wall


def _scaling_breakdown(shapes: Sequence[Mapping[str, Any]]) -> str:
    """The 2-vs-1 ratio taken apart, exactly (up to rounding) since wall = (items + no item) /
    workers: 2 x (CPU s per item, 1 / 2) x (CPU per wall s in an item, 2 / 1) x (1 - no item
    at 2) / (1 - no item at 1)."""
    rows = []
    for shape in shapes:
        runs = shape["runs"]
        (cpu1, got1), (cpu2, got2) = item_means(runs, 1), item_means(runs, 2)
        idle1, share = slot_shares(runs, 1)["idle"], slot_shares(runs, 2)
        product = 2 * cpu1 / cpu2 * got2 / got1 * (1 - share["idle"]) / (1 - idle1)
        rows.append([
            shape["shape"],
            f"{fmt(cpu1, 2)} → {fmt(cpu2, 2)}",
            f"{fmt(got1, 3)} → {fmt(got2, 3)}",
            f"{100 * idle1:.1f} → {100 * share['idle']:.1f} %",
            f"{100 * share['tail']:.1f} %",
            f"{100 * share['first']:.1f} %",
            f"{1000 * share['gap_s']:.0f} ms",
            f"{product:.2f}×",
            f"{shape['ratio_2_vs_1']:.2f}×",
        ])  # fmt: skip
    header = ["pass", "CPU s per item, 1 → 2 workers", "CPU per wall s in an item, 1 → 2",
              "slot time in no item, 1 → 2", "of 2's: tail", "of 2's: pool start + first payload",
              "of 2's: gap per item", "2 × the ratios × (1 − no item) ratio",
              "measured 2 vs 1"]  # fmt: skip
    return markdown_table(header, rows)


def preprocess_scaling_run(results_dir: Path, name: str) -> str:
    """Frames/s of the stereo pass per worker count and shape (a benchmark_preprocess JSON),
    the 2-vs-1-worker ratio against its target and its spread over rounds, the ceiling the
    machine sets (the matching alone in 1 vs 2 processes), the CPU per frame and the cores other
    processes took meanwhile, then the machine, time and command, and where the 2 workers'
    time went."""
    result = load_results(results_dir, name)
    rows = []
    for shape in result["shapes"]:
        pool, own, kernel = (
            [shape["one_worker"], shape["two_workers"]],
            shape["reference"],
            shape["kernel"],
        )
        verdict = "meets" if shape["meets_target"] else "misses"
        spread, cpu_per_call = shape["round_ratios"], kernel["cpu_s_per_call"]
        rows.append([
            shape["shape"],
            shape["resolution"],
            f"{shape['stereo']['num_disparities']} from {shape['stereo']['min_disparity']}",
            _pair(pool, lambda r: r["frames_per_s"]),
            f"{shape['ratio_2_vs_1']:.2f}× ({verdict} ≥ {shape['target']}×)",
            f"{min(spread):.2f}–{max(spread):.2f}×",
            f"{kernel['ratio_2_vs_1']:.2f}× ({' → '.join(fmt(v, 2) for v in cpu_per_call)})",
            _pair(pool, lambda r: r["cpu_s_per_frame"]),
            _pair(pool, lambda r: r["others_cores"]),
            f"{fmt(own['frames_per_s'], 2)} ({own['cv_threads']} threads)",
        ])  # fmt: skip
    header = ["pass", "frames", "disparities (px)", "frames/s, 1 → 2 workers", "2 vs 1",
              f"2 vs 1 per round ({result['rounds']} rounds)",
              "matching alone, 2 vs 1 processes (CPU s/call, 1 → 2)", "CPU s/frame, 1 → 2",
              "cores other processes took, 1 → 2",
              "1 process, OpenCV threads (frames/s)"]  # fmt: skip
    machine, ceiling = read_machine(result), result["compute_ceiling"]
    note = (
        f"\n{machine['cpu_count']} CPUs ({machine['cpu']}), OpenCV {machine['opencv']}, "
        f"{result['date'][:16].replace('T', ' ')} UTC, load average "
        f"{fmt_loadavg(result['loadavg_before'])} before; "
        f"{result['per_worker']} frames per worker per run, pool start and tail included; "
        f"a pure-Python loop scales {ceiling['ratio_2_vs_1']:.2f}× on 2 processes; "
        f"`{result['command']}`.\n"
    )
    return markdown_table(header, rows) + note + "\n" + _scaling_breakdown(result["shapes"])


# One table per run of scripts/benchmark_preprocess.py: the first, its repeat minutes later,
# one with nothing else running, and Holopix50k alone with 16 frames per worker.
for _tag in ("preprocess_scaling", "preprocess_scaling_repeat", "preprocess_scaling_idle",
             "preprocess_scaling_long"):  # fmt: skip
    TABLES.register(_tag)(functools.partial(preprocess_scaling_run, name=f"{_tag}.json"))
