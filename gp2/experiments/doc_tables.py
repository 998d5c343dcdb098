"""Tables in the docs are generated from committed result JSON, never typed by hand.

A markdown file marks each generated block with ``<!-- table:NAME -->`` ... ``<!-- /table:NAME -->``
lines. :func:`fill_tables` replaces every block with what the renderer registered under ``NAME``
(:data:`gp2.tables.TABLES`) makes of its JSON file (``docs/results/*.json``), so
``scripts/make_tables.py`` rewrites the docs after a rerun and a test checks that the committed
docs equal what their JSON renders to. The experiments' tables (demo, ablation, frontier, PCM)
are here; each benchmark's sit beside the benchmark that writes its JSON (``gp2.bench``), which
this module imports so that every table is registered.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import gp2.bench  # noqa: F401  (registers the benchmarks' tables)
from gp2.tables import (
    TABLES,
    fmt,
    fmt_loadavg,
    fmt_machine,
    fmt_stats,
    load_results,
    markdown_table,
)

__all__ = ["BLOCK", "TABLES", "fill_tables", "fmt", "fmt_stats", "load_results", "markdown_table"]

BLOCK = re.compile(
    r"(?P<open><!-- table:(?P<name>[\w.-]+) -->\n)(?P<body>.*?)"
    r"(?P<close><!-- /table:(?P=name) -->)",
    re.S,
)


def fill_tables(text: str, results_dir: Path) -> str:
    """``text`` with the body of every marked block re-rendered from ``results_dir``."""

    def replace(match: re.Match[str]) -> str:
        body = TABLES.get(match["name"])(results_dir).rstrip("\n") + "\n"
        return match["open"] + body + match["close"]

    return BLOCK.sub(replace, text)


# --- the tables ---------------------------------------------------------------------------------

# The rescored shift costs are ~0.002 on the rooms: one decimal more than the other columns.
EXTRA_DIGITS = {"shift_cost": 1}
DEMO_COLUMNS = (
    ("scale_delta1_err", "scale-only δ1.25 err"),
    ("scale_shift_delta1_err", "scale+shift δ1.25 err"),
    ("shift_cost", "shift cost (median)"),
    ("scale_right_angle_err_deg", "right-angle err (°)"),
    ("seconds", "wall time (s)"),
)


def _demo_digits(key: str) -> int:
    return 1 if key == "seconds" else 4 + EXTRA_DIGITS.get(key, 0)


@TABLES.register("demo")
def demo_table(results_dir: Path) -> str:
    """The demo's two runs (``demo.json``: its ``demo_results.json`` plus how it was run)."""
    demo = load_results(results_dir, "demo.json")
    rows = [
        [run, *(fmt(values[key], _demo_digits(key)) for key, _ in DEMO_COLUMNS)]
        for run, values in demo["runs"].items()
    ]
    return markdown_table(["run", *(title for _, title in DEMO_COLUMNS)], rows)


@TABLES.register("demo_printed")
def demo_printed(results_dir: Path) -> str:
    """What the demo command printed, with its wall time and machine."""
    demo = load_results(results_dir, "demo.json")
    took = f"took {demo['wall_time_s'] / 60:.1f} min"
    if demo.get("completed_from_finished_runs"):
        took = "(completing the record of runs an earlier invocation trained, `min` each)"
    if demo.get("rescored"):
        took = "(scoring again, after a change of metric, runs an earlier invocation trained)"
    return (
        f"`{demo['command']}` {took} on a {fmt_machine(demo['machine'])} "
        f"({demo['date']}) and printed:\n\n```\n{demo['printed'].rstrip()}\n```\n"
    )


ABLATION_COLUMNS = (
    ("scale_delta1_err", "scale-only δ"),
    ("scale_shift_delta1_err", "scale+shift δ"),
    ("shift_cost", "shift cost"),
    ("scale_right_angle_err_deg", "right-angle (°)"),
    ("scale_rel", "rel"),
    ("scale_point_rmse", "point RMSE (m)"),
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
                cells_text = [
                    fmt_stats(metrics.get(key), 3 + EXTRA_DIGITS.get(key, 0))
                    for key, _ in ABLATION_COLUMNS
                ]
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
        result = load_results(results_dir, file_name)
        if "meta" in result:  # written before the runs recorded their invocations
            meta = result["meta"]
            note = f" ({meta['wall_time_note']})" if meta.get("wall_time_note") else ""
            return (
                f"`{meta['command']}` took {meta['wall_time_s'] / 60:.1f} min{note}, on "
                f"{meta['machine']}, {meta['date']}.\n"
            )
        wall, sealed = result["wall"], result["evaluation"].get("sealed")
        runs = ", ".join(f"{i['seconds'] / 60:.1f} min" for i in wall["invocations"])
        split = (
            f"scored on the sealed split(s) {', '.join(sealed['splits'])} (first scored "
            f"{sealed['first_scored_utc']}{_rescored(sealed)}, recipe frozen at "
            f"{sealed['frozen_commit'][:10]})"
            if sealed
            else f"scored on split {result['evaluation']['split']}"
        )
        return (
            f"Recorded invocations: {runs} (from {wall['first_started_utc']} to "
            f"{wall['finished_utc']}), on a {fmt_machine(result['machine'])}; {split}.\n"
        )

    return render


# Each ablation-style results file: its meta line, its cells table and its claim lines.
for _tag in ("ablation_quick", "ablation", "backbones"):
    TABLES.register(f"{_tag}_meta")(run_meta(f"{_tag}.json"))
    TABLES.register(_tag)(ablation_table(f"{_tag}.json"))
    TABLES.register(f"{_tag}_claims")(ablation_claims(f"{_tag}.json"))


# Which of a frontier row's settings the table shows (the JSON keeps all of them).
FRONTIER_SETTINGS = ("res", "num", "widths", "batch", "lr", "seed", "channels_last", "preset")


def _rescored(sealed: Mapping[str, Any]) -> str:
    """``", last scored <time>"`` when the split was scored again after its first scoring."""
    last = sealed.get("last_scored_utc")
    return f", last scored {last}" if last and last != sealed["first_scored_utc"] else ""


def _setting_text(setting: Any) -> str:
    if not isinstance(setting, dict):
        return str(setting)
    return ", ".join(f"{key} {setting[key]}" for key in FRONTIER_SETTINGS if key in setting)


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
            fmt_loadavg(row.get("loadavg")),
            fmt(row.get("gp2_scale_delta") or row.get("const_scale_delta")),
            fmt(row.get("gp2_affine_delta")),
            fmt(row.get("utss_scale_delta")),
        ])  # fmt: skip
    # The rows' disparity-shift error (a regression intercept) read a log-log slope as a shift,
    # and two of its values were computed with a known bug: the column is dropped, not shown.
    header = ["lever", "setting", "steps", "ms/step", "loadavg", "scale δ", "scale+shift δ",
              "UTSS-only scale δ"]  # fmt: skip
    return markdown_table(header, rows)


# --- the point-cloud module: focal and shift recovery ------------------------------------------

PCM_ROWS = (
    ("pcm", "PCM trained here: recovered focal and shift"),
    ("best_constant_focal", "best constant focal of the training scenes (the PCM's shift)"),
    ("constant_focal_and_shift", "best constant focal and shift of the training scenes"),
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
    checks = [f"- {'PASS' if c['passed'] else 'FAIL'}: {c['check']}" for c in result["checks"]]
    for comparison in result["comparisons"]:
        a, b = comparison["compared"]
        diff = comparison["focal_rel_err_diff"]
        checks.append(
            f"- focal error {a} − {b} = {fmt(diff['mean'], 4)} (paired over {diff['n']} scenes: "
            f"t({diff['df']}) = {fmt(diff['t'], 2)}, p = {diff['p']:.2g})"
        )
    scenes = result["scenes"]
    sealed = result.get("sealed")
    split = (
        f"sealed split {', '.join(sealed['splits'])}, seed {scenes['seed']}, first scored "
        f"{sealed['first_scored_utc']}, recipe frozen at {sealed['frozen_commit'][:10]}"
        if sealed
        else f"{scenes['split']} split"
    )
    constant = result["constant_baseline"]["fitted_on"]
    note = (
        f"{scenes['num']} held-out scenes ({split}; {scenes['size'][0]}×{scenes['size'][1]} px), "
        f"mean ± std over scenes; the constants fitted on {constant['num']} {constant['split']} "
        f"scenes; `{result['command']}`, {result['date']}. LeReS: {leres['note']}."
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
        stats = (
            f"t({diff['df']}) = {fmt(diff['t'], 2)}, p = {diff['p']:.2g}"
            if "t" in diff
            else f"± {fmt(diff['se'], 4)}, ± 1 standard error"
        )
        notes.append(
            f"- focal error {a} − {b} = {fmt(diff['mean'], 4)} (paired over the same "
            f"{diff['n']} scenes; {stats})"
        )
    return "\n".join([markdown_table(header, rows).rstrip("\n"), "", *notes])


@TABLES.register("pcm_runs")
def pcm_runs_table(results_dir: Path) -> str:
    """The headline PCM (``pcm.json``): its settings and its scores on the sealed split."""
    return _pcm_runs_table(load_results(results_dir, "pcm.json"))


@TABLES.register("pcm_levers_dev")
def pcm_levers_dev_table(results_dir: Path) -> str:
    """The design rounds (``pcm_levers_dev.json``): what each lever did, scored during
    development on the earlier test scenes (base seed 0), which are development scenes now."""
    return _pcm_runs_table(load_results(results_dir, "pcm_levers_dev.json"))


@TABLES.register("pcm_val")
def pcm_val_table(results_dir: Path) -> str:
    """The designs compared on the validation scenes (``pcm_val.json``), before the test split."""
    return _pcm_runs_table(load_results(results_dir, "pcm_val.json"))


@TABLES.register("pcm_sampling")
def pcm_sampling_table(results_dir: Path) -> str:
    """Pixel sampling against the official voxel de-duplication, each trained and scored alike
    (``pcm_sampling.json``, the earlier design: official α range, no normals)."""
    return _pcm_runs_table(load_results(results_dir, "pcm_sampling.json"))
