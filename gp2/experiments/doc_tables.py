"""Tables in the docs are generated from committed result JSON, never typed by hand.

A markdown file marks each generated block with ``<!-- table:NAME -->`` ... ``<!-- /table:NAME -->``
lines. :func:`fill_tables` replaces every block with what the renderer registered under ``NAME``
makes of its JSON file (``docs/results/*.json``), so ``scripts/make_tables.py`` rewrites the docs
after a rerun and a test checks that the committed docs equal what their JSON renders to.
"""

from __future__ import annotations

import functools
import json
import math
import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from gp2.registry import Registry

BLOCK = re.compile(
    r"(?P<open><!-- table:(?P<name>[\w.-]+) -->\n)(?P<body>.*?)"
    r"(?P<close><!-- /table:(?P=name) -->)",
    re.S,
)
TABLES = Registry("doc table")
"""name -> ``render(results_dir) -> markdown``."""


def fill_tables(text: str, results_dir: Path) -> str:
    """``text`` with the body of every marked block re-rendered from ``results_dir``."""

    def replace(match: re.Match[str]) -> str:
        body = TABLES.get(match["name"])(results_dir).rstrip("\n") + "\n"
        return match["open"] + body + match["close"]

    return BLOCK.sub(replace, text)


def load_results(results_dir: Path, name: str) -> Any:
    """``results_dir/name``, with a one-line error naming it when it is missing."""
    path = Path(results_dir) / name
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such result file (rerun the experiment behind it)")
    return json.loads(path.read_text(encoding="utf-8"))


def fmt(value: float | None, digits: int = 3) -> str:
    """A number for a table cell; a missing or NaN value shows as an en dash."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    return f"{value:.{digits}f}"


def fmt_stats(stats: Mapping[str, Any] | None, digits: int = 3) -> str:
    """``mean ± std`` of a seed summary ``{"mean", "std", "n"}``."""
    if not stats or stats.get("mean") is None:
        return "–"
    return f"{fmt(stats['mean'], digits)} ± {fmt(stats['std'], digits)}"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A GitHub markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in rows]) + "\n"


# --- the tables ---------------------------------------------------------------------------------

DEMO_COLUMNS = (
    ("uts_delta1_err", "scale-only δ1.25 err"),
    ("affine_delta1_err", "scale+shift δ1.25 err"),
    ("disparity_shift_err", "disparity-shift err"),
    ("right_angle_err_deg", "right-angle err (°)"),
    ("seconds", "wall time (s)"),
)


@TABLES.register("demo")
def demo_table(results_dir: Path) -> str:
    """The demo's two runs (``demo.json``: its ``demo_results.json`` plus how it was run)."""
    demo = load_results(results_dir, "demo.json")
    rows = [
        [run, *(fmt(values[key], 1 if key == "seconds" else 4) for key, _ in DEMO_COLUMNS)]
        for run, values in demo["runs"].items()
    ]
    return markdown_table(["run", *(title for _, title in DEMO_COLUMNS)], rows)


@TABLES.register("demo_printed")
def demo_printed(results_dir: Path) -> str:
    """What the demo command printed, with its wall time and machine."""
    demo = load_results(results_dir, "demo.json")
    minutes = demo["wall_time_s"] / 60
    return (
        f"`{demo['command']}` took {minutes:.1f} min on the {demo['machine']} "
        f"({demo['date']}) and printed:\n\n```\n{demo['printed'].rstrip()}\n```\n"
    )


ABLATION_COLUMNS = (
    ("delta1_err", "scale-only δ"),
    ("structure_delta1_err", "scale+shift δ"),
    ("disparity_shift_err", "shift err"),
    ("right_angle_err_deg", "right-angle (°)"),
    ("rel", "rel"),
    ("point_rmse", "point RMSE (m)"),
)


def ablation_table(file_name: str) -> Callable[[Path], str]:
    """Cells x test splits of an ablation results file, mean ± std over seeds."""

    def render(results_dir: Path) -> str:
        cells = load_results(results_dir, file_name)["cells"]
        rows = []
        for name, cell in cells.items():
            for split, metrics in cell["metrics"].items():
                if split == "all" and len(cell["metrics"]) > 2:
                    continue
                seeds = len(cell["seeds"])
                cells_text = [fmt_stats(metrics.get(key)) for key, _ in ABLATION_COLUMNS]
                rows.append([name, split, str(seeds), *cells_text])
        header = ["run", "test", "seeds", *(title for _, title in ABLATION_COLUMNS)]
        return markdown_table(header, rows)

    return render


def ablation_claims(file_name: str) -> Callable[[Path], str]:
    """The claim checks of an ablation results file as PASS/FAIL lines."""

    def render(results_dir: Path) -> str:
        checks = load_results(results_dir, file_name)["checks"]
        lines = [
            f"{'PASS' if c['passed'] else 'FAIL'} [{c['split']}]: {c['claim']} ({c['detail']})"
            for c in checks
        ]
        return "```\n" + "\n".join(lines) + "\n```\n"

    return render


def run_meta(file_name: str) -> Callable[[Path], str]:
    """How a results file was made: its command, wall time, machine, date and note."""

    def render(results_dir: Path) -> str:
        meta = load_results(results_dir, file_name)["meta"]
        note = f" ({meta['wall_time_note']})" if meta.get("wall_time_note") else ""
        return (
            f"`{meta['command']}` took {meta['wall_time_s'] / 60:.1f} min{note}, on "
            f"{meta['machine']}, {meta['date']}.\n"
        )

    return render


TABLES.register("ablation_meta")(run_meta("ablation.json"))
TABLES.register("ablation_quick_meta")(run_meta("ablation_quick.json"))
for _file, _tag in (("ablation_quick.json", "ablation_quick"), ("ablation.json", "ablation")):
    TABLES.register(_tag)(ablation_table(_file))
    TABLES.register(f"{_tag}_claims")(ablation_claims(_file))


# Which of a frontier row's settings the table shows (the JSON keeps all of them).
FRONTIER_SETTINGS = ("res", "num", "widths", "batch", "lr", "seed", "channels_last", "preset")


def _setting_text(setting: Any) -> str:
    if not isinstance(setting, dict):
        return str(setting)
    return ", ".join(f"{key} {setting[key]}" for key in FRONTIER_SETTINGS if key in setting)


def _loadavg(value: Any) -> str:
    if value is None:
        return "–"
    return value if isinstance(value, str) else "/".join(str(v) for v in value)


@TABLES.register("frontier")
def frontier_table(results_dir: Path) -> str:
    """The regime search: each lever's setting against quality and measured time per step
    (bench-only rows have no quality; the constant-prediction rows no time)."""
    rows = []
    for row in load_results(results_dir, "frontier.json")["rows"]:
        ms = row.get("sec_per_step")
        rows.append([
            row["lever"],
            _setting_text(row.get("setting")),
            str(row.get("steps", "–")),
            fmt(None if ms is None else ms * 1000, 0),
            _loadavg(row.get("loadavg")),
            fmt(row.get("gp2_scale_delta") or row.get("const_scale_delta")),
            fmt(row.get("gp2_affine_delta")),
            fmt(row.get("gp2_shift_err")),
            fmt(row.get("utss_scale_delta")),
        ])  # fmt: skip
    header = ["lever", "setting", "steps", "ms/step", "loadavg", "scale δ", "scale+shift δ",
              "shift err", "UTSS-only scale δ"]  # fmt: skip
    return markdown_table(header, rows)


# --- training-data throughput per dataset shape (scripts/benchmark_data.py) --------------------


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
    machine = data["machine"]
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


# --- preprocessing at scale (scripts/benchmark_preprocess.py) ---------------------------------


def _pair(runs: Sequence[Mapping[str, Any]], value: Callable[[Mapping[str, Any]], float]) -> str:
    return " → ".join(fmt(value(run), 2) for run in runs)


def _pool_runs(runs: Sequence[Mapping[str, Any]], workers: int) -> list[Mapping[str, Any]]:
    return [r for r in runs if r["workers"] == workers and r["pool"]]


def _slot_shares(runs: Sequence[Mapping[str, Any]], workers: int = 2) -> dict[str, float]:
    """Where the ``workers``-worker runs' slot time (workers x wall) went: no item at all, the
    tail (a worker done, another on its last item), the wait for the first item, and the gaps
    between items (seconds per item)."""
    picked = _pool_runs(runs, workers)
    slot = sum(workers * r["seconds"] for r in picked)
    idle, tail = sum(r["idle_slot_s"] for r in picked), sum(r["tail_slot_s"] for r in picked)
    first = sum(workers * r["first_item_after_s"] for r in picked)
    gaps = (idle - tail - first) / sum(r["frames"] for r in picked)
    return {"idle": idle / slot, "tail": tail / slot, "first": first / slot, "gap_s": gaps}


def _item_means(runs: Sequence[Mapping[str, Any]], workers: int) -> tuple[float, float]:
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
        (cpu1, got1), (cpu2, got2) = _item_means(runs, 1), _item_means(runs, 2)
        idle1, share = _slot_shares(runs, 1)["idle"], _slot_shares(runs, 2)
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
    machine, ceiling = result["machine"], result["compute_ceiling"]
    note = (
        f"\n{machine['cpu_count']} CPUs ({machine['processor']}), OpenCV {machine['opencv']}, "
        f"{result['date'][:16].replace('T', ' ')} UTC, load average "
        f"{_loadavg(result['loadavg_before'])} before; "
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


# --- the point-cloud module (issue #16): focal and shift recovery ------------------------------

PCM_ROWS = (
    ("pcm", "PCM trained here: recovered focal and shift"),
    ("fixed_60deg", "fixed 60° vertical FOV (the PCM's shift)"),
    ("true_intrinsics", "true intrinsics (the PCM's shift)"),
    ("no_recovery", "no recovery: 60°, no shift correction"),
)
PCM_METRIC_COLUMNS = (("focal_rel_err", "focal error abs(f̂−f)/f"), ("shift_err", "shift error"),
                      ("point_rmse", "point RMSE (rel.)"))  # fmt: skip


def _mean_std(result: Mapping[str, Any], metric: str, row: str) -> str:
    mean = result.get(metric, {}).get(row)
    if mean is None:
        return "–"
    return f"{fmt(mean)} ± {fmt(result['std'][metric][row])}"


@TABLES.register("pcm")
def pcm_table(results_dir: Path) -> str:
    """Focal, shift and point-cloud recovery on held-out synthetic scenes, the targets' checks
    and LeReS's published focal accuracy for context."""
    result = load_results(results_dir, "pcm.json")
    rows = [[title] + [_mean_std(result, m, row) for m, _ in PCM_METRIC_COLUMNS]
            for row, title in PCM_ROWS]  # fmt: skip
    leres = result["published"]["leres"]
    rows.append([f"LeReS, published ({leres['source']})", leres["value"] or "–", "–", "–"])
    table = markdown_table(["row"] + [title for _, title in PCM_METRIC_COLUMNS], rows)
    focal, rmse = result["focal_rel_err"], result["point_rmse"]
    ratio = focal["fixed_60deg"] / focal["pcm"]
    to_true = abs(rmse["pcm"] - rmse["true_intrinsics"])
    to_guess = abs(rmse["pcm"] - rmse["fixed_60deg"])
    checks = [
        f"- focal error, fixed 60° / PCM = {ratio:.2f}× (target ≥ 2×): "
        f"{'PASS' if ratio >= 2 else 'FAIL'}",
        f"- point RMSE with the recovered focal is {to_true:.3f} from the true intrinsics' and "
        f"{to_guess:.3f} from the 60° guess's (target: closer to the true intrinsics): "
        f"{'PASS' if to_true < to_guess else 'FAIL'}",
    ]
    scenes = result["scenes"]
    note = (
        f"{scenes['num']} held-out scenes ({scenes['split']} split, {scenes['size'][0]}×"
        f"{scenes['size'][1]} px), mean ± std over scenes; `{result['command']}`, "
        f"{result['date']}. LeReS: {leres['note']}."
    )
    return "\n".join([table.rstrip("\n"), "", *checks, "", note])


def _pcm_runs_table(result: Mapping[str, Any]) -> str:
    """One row per trained PCM of an ``eval_pcm.py`` JSON (its settings and scores), then each
    paired focal comparison."""
    rows = []
    for label, run in result["runs"].items():
        mean, std = run["mean"]["pcm"], run["std"]["pcm"]
        model = run["model"]
        alpha = (run.get("task") or {}).get("options", {}).get("scale_range", [0.6, 1.25])
        scenes = sum(spec.get("num", 0) for spec in run.get("train_scenes") or [])
        focal_space = ((run.get("loss") or {}).get("options") or {}).get("focal_space", "linear")
        rows.append([
            label, model.get("sampling", "pixels"), "yes" if model.get("normals") else "no",
            f"[{fmt(alpha[0], 2)}, {fmt(alpha[1], 2)}]", focal_space, str(scenes),
            str(model.get("num_points")),
            str(run["steps"]), fmt(run["train_wall_s"], 0),
            f"{fmt(mean['focal_rel_err'])} ± {fmt(std['focal_rel_err'])}",
            f"{fmt(mean['shift_err'])} ± {fmt(std['shift_err'])}",
            f"{fmt(mean['point_rmse'])} ± {fmt(std['point_rmse'])}",
        ])  # fmt: skip
    header = ["run", "sampling", "normals", "α range", "α loss", "train scenes", "points",
              "steps", "train wall s", "focal error", "shift error", "point RMSE"]  # fmt: skip
    notes = []
    for comparison in result["comparisons"]:
        a, b = comparison["compared"]
        diff = comparison["focal_rel_err_diff"]
        verdict = "beyond" if diff["significant"] else "within"
        notes.append(
            f"- focal error {a} − {b} = {fmt(diff['mean'], 4)} ± {fmt(diff['se'], 4)} (paired "
            f"over the same {diff['n']} scenes, ± 1 standard error; {verdict} 2 standard errors)"
        )
    return "\n".join([markdown_table(header, rows).rstrip("\n"), "", *notes])


@TABLES.register("pcm_runs")
def pcm_runs_table(results_dir: Path) -> str:
    """The PCMs behind the headline (``pcm.json``): what each lever does, trained alike."""
    return _pcm_runs_table(load_results(results_dir, "pcm.json"))


@TABLES.register("pcm_val")
def pcm_val_table(results_dir: Path) -> str:
    """The designs compared on the validation scenes (``pcm_val.json``), before the test split."""
    return _pcm_runs_table(load_results(results_dir, "pcm_val.json"))


@TABLES.register("pcm_sampling")
def pcm_sampling_table(results_dir: Path) -> str:
    """Pixel sampling against the official voxel de-duplication, each trained and scored alike
    (``pcm_sampling.json``, the earlier design: official α range, no normals)."""
    return _pcm_runs_table(load_results(results_dir, "pcm_sampling.json"))


# --- latency (scripts/benchmark_latency.py: latency.json, leres_fast_options.json) -------------

LATENCY_LABELS = {
    "lite0_lrn": "Lite0-LRN",
    "b5_lrn": "B5-LRN",
    "leres_resnext101": "LeReS (ResNeXt-101)",
    "leres_pcm": "LeReS + PCM",
}


def _ms_iqr(stats: Mapping[str, Any] | None) -> str:
    if not stats:
        return "–"
    return f"{stats['median_ms']:.0f} [{stats['iqr_ms']:.0f}]"


def _run_line(data: Mapping[str, Any]) -> str:
    m, s = data["machine"], data["settings"]
    return (
        f"`{data['command']}` on {data['date'][:10]}: {m['cpu']} ({m['cpu_count']} cores, "
        f"{m['threads']} thread), torch {m['torch']}, {s['size']}×{s['size']}, batch "
        f"{s['batch']}, {s['runs']} interleaved rounds after {s['warmup']} warm-up call(s) each; "
        f"load average before/after {_loadavg(_rounded(data['loadavg_before_after'][0]))} / "
        f"{_loadavg(_rounded(data['loadavg_before_after'][1]))}.\n\n"
    )


def _rounded(values: Sequence[float] | None) -> list[float] | None:
    return None if values is None else [round(v, 2) for v in values]


def _official_cell(name: str, modes: Mapping[str, Any], record: Mapping[str, Any]) -> str:
    if "official" in modes:
        return _ms_iqr(modes["official"])
    old = record.get("models", {}).get(name)
    return f"{old['official_eager_ms']:.0f}†" if old else "–"


@TABLES.register("latency")
def latency_table(results_dir: Path) -> str:
    """Median ms [IQR] per model and mode from one interleaved run, the fast path's build cost,
    the official implementation where measured in that run (else the dated record, marked †),
    and the cross-model ratios."""
    data = load_results(results_dir, "latency.json")
    record = data.get("official_record", {})
    rows = []
    for name, modes in data["models"].items():
        eager, fast = modes["eager"], modes["fast"]
        rows.append([
            LATENCY_LABELS.get(name, name),
            _ms_iqr(eager),
            _ms_iqr(fast),
            f"{eager['median_ms'] / fast['median_ms']:.2f}×",
            _build_cell(fast),
            f"{fast['max_abs_diff']:.1e}",
            _other_graph_cell(modes),
            _official_cell(name, modes, record),
        ])  # fmt: skip
    header = ["model", "eager ms [IQR]", "fast ms [IQR]", "fast/eager",
              "fast build + warm-up calls s",
              "max abs diff (fast)", "other graph choice ms [IQR]",
              "official implementation ms [IQR]"]  # fmt: skip
    lines = [_run_line(data), markdown_table(header, rows), "\n"]
    for row in data["ratios"]["cross_model"]:
        a, b = LATENCY_LABELS.get(row["a"], row["a"]), LATENCY_LABELS.get(row["b"], row["b"])
        lines.append(f"- {a} / {b}: {fmt(row['eager'], 2)} eager, {fmt(row['fast'], 2)} fast "
                     f"(the paper's GPU figure: {fmt(row['paper_gpu'], 2)}).\n")  # fmt: skip
    lines.append(f"- PCM weights: {data['pcm_weights']}.\n")
    measured = {n: m["official"] for n, m in data["models"].items() if "official" in m}
    if measured:
        lines.append(_official_measured_line(measured, data))
    elif record:
        lines.append("\n" + _official_record_line(record))
    return "".join(lines)


def _build_cell(fast: Mapping[str, Any]) -> str:
    if "build_s" not in fast:
        return "–"
    return f"{fast['build_s']:.1f} + {sum(fast.get('warmup_ms', [])) / 1e3:.1f}"


def _other_graph_cell(modes: Mapping[str, Any]) -> str:
    """The fast path with the other frozen-graph choice, which says why the model has its own."""
    alt = modes.get("fast_alt")
    if not alt:
        return "–"
    return f"{'frozen' if alt['frozen_graph'] else 'not frozen'}: {_ms_iqr(alt)}"


def _official_measured_line(measured: Mapping[str, Any], data: Mapping[str, Any]) -> str:
    """The official rows' source and their agreement with gp2's eager output."""
    source = data.get("official_source", {})
    deps = ", ".join(f"{k} {v}" for k, v in source.get("dependencies", {}).items())
    commit = source.get("commit") or "an unknown commit"
    speed = "; ".join(
        f"{LATENCY_LABELS.get(n, n)} {data['ratios']['official_over_gp2_eager'][n]:.2f}× gp2 "
        f"eager's time, max abs diff from it {r['max_abs_diff']:.1e}"
        for n, r in measured.items()
    )
    return (
        f"- Official implementation (measured in this run, the same weights): "
        f"SamsungLabs/geometry-preserving-de at {commit[:12]} ({deps}): {speed}.\n"
    )


def _official_record_line(record: Mapping[str, Any]) -> str:
    parts = [
        f"{LATENCY_LABELS.get(n, n)} official {r['official_eager_ms']:.0f} ms vs gp2 eager "
        f"{r['gp2_eager_ms']:.0f} / fast {r['gp2_fast_ms']:.0f} ms "
        f"({r['official_eager_ms'] / r['gp2_eager_ms']:.1f}× faster eager)"
        for n, r in record["models"].items()
    ]
    head = f"† Official implementation, {record['date']}, {record['machine']}, {record['settings']}"
    return f"{head}: " + "; ".join(parts) + f". Source: {record['source']}.\n"


@TABLES.register("leres_fast_options")
def leres_fast_options_table(results_dir: Path) -> str:
    """Each LeReS fast-path candidate from one interleaved run: speed-up, build + warm-up time,
    and its largest output difference from eager."""
    data = load_results(results_dir, "leres_fast_options.json")
    rows = []
    for name, r in data["options"].items():
        if "median_ms" not in r:
            rows.append([f"`{name}`", "failed", "–", "–", "–", r.get("error", "–")])
            continue
        rows.append([
            f"`{name}`",
            _ms_iqr(r),
            f"{r['speedup_vs_eager']:.2f}×",
            f"{r['max_abs_diff']:.1e}",
            f"{r['build_and_warmup_s']:.1f}",
            "",
        ])  # fmt: skip
    header = ["option", "ms [IQR]", "vs eager", "max abs diff", "build + warm-up s", "note"]
    flags = ", ".join(f"{k} {v}" for k, v in data["cpu_flags"].items())
    return _run_line(data) + f"CPU features: {flags}.\n\n" + markdown_table(header, rows)


# --- where a training sample's time goes, per dataset shape (scripts/benchmark_data.py) --------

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
