"""The latency regression guard: a committed baseline of same-run ratios
(``docs/results/latency_baseline.json``) and a rerun that fails when one of them drops by more
than the baseline's ``tolerance`` (15 %).

Each ratio is a reference's time over the guarded path's, so it drops when the guarded path
gets slower against the reference measured beside it (the load of a shared machine moves both
alike; the times themselves do not compare between runs):

- ``<model> default vs fast``: the default path (the model as built) against the fast path;
- ``<model> default vs official``: against the official code, where it runs (``--official`` or
  ``$GP2_OFFICIAL_PATH``) and the baseline has it;
- ``<model> default vs leres_resnext101 default``: each LRN's default path against LeReS's.

The ratios depend on the CPU: a baseline made on another CPU model is still compared, with a
line saying so (rerun ``--make-baseline`` on the machine that guards).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from gp2.bench.latency import DEFAULT_MODELS, latency_report, ms_iqr, run_line
from gp2.bench.machine import read_machine
from gp2.bench.official import OFFICIAL_PATH_ENV
from gp2.tables import TABLES, load_results, markdown_table

GUARD_MODELS = ("lite0_lrn", "b5_lrn", "unet_small", "leres_resnext101")
GUARD_MODES = ("default", "fast")
LERES = "leres_resnext101"
LRN_MODELS = ("lite0_lrn", "b5_lrn")
TOLERANCE = 0.15
BASELINE_FILE = "latency_baseline.json"


def guard_ratios(results: Mapping[str, Mapping[str, Any]]) -> dict[str, float]:
    """The guarded ratios (see the module docstring) of one run's per-model results."""
    med = {(n, m): r[m]["median_ms"] for n, r in results.items() for m in r}
    out = {}
    for name in results:
        for reference in ("fast", "official"):
            if (name, reference) in med:
                out[f"{name} default vs {reference}"] = med[name, reference] / med[name, "default"]
    for name in LRN_MODELS:
        if (name, "default") in med and (LERES, "default") in med:
            out[f"{name} default vs {LERES} default"] = med[LERES, "default"] / med[name, "default"]
    return out


def guard_run(
    argv: Sequence[str],
    models: Sequence[str] = GUARD_MODELS,
    runs: int = 5,
    warmup: int = 1,
    size: int = 384,
    official: Path | None = None,
) -> dict[str, Any]:
    """One guard measurement: the default and fast modes of ``models`` (and the official code,
    ``official`` or ``$GP2_OFFICIAL_PATH`` where set) in one loop, with its guarded ratios."""
    official = official or (Path(os.environ[OFFICIAL_PATH_ENV])
                            if os.environ.get(OFFICIAL_PATH_ENV) else None)  # fmt: skip
    report = latency_report(models, argv, GUARD_MODES, size=size, runs=runs, warmup=warmup,
                            official=official)  # fmt: skip
    return {**report, "tolerance": TOLERANCE, "guard_ratios": guard_ratios(report["models"])}


def run_defaults(baseline: Mapping[str, Any] | None, make_baseline: bool) -> dict[str, Any]:
    """The models, input size, timed rounds, warm-up calls and threads of a run not told
    otherwise: a guard run repeats its ``baseline``'s; a new baseline takes the guard's (5 rounds
    after 1 warm-up call, 1 thread); any other run the benchmark's (10 after 2, torch's
    threads); all at 384x384."""
    if baseline is not None:
        settings = baseline["settings"]
        return {
            "models": list(baseline["models"]),
            "threads": read_machine(baseline)["threads"],
            **{key: settings[key] for key in ("size", "runs", "warmup")},
        }
    if make_baseline:
        return {"models": list(GUARD_MODELS), "size": 384, "runs": 5, "warmup": 1, "threads": 1}
    return {"models": list(DEFAULT_MODELS), "size": 384, "runs": 10, "warmup": 2, "threads": None}


def check(baseline: Mapping[str, Any], run: Mapping[str, Any]) -> tuple[list[str], bool]:
    """One line per ratio (PASS, FAIL, or skip where only one side has it) and whether none
    failed: a ratio fails when it is below ``(1 - tolerance)`` times the baseline's."""
    tolerance = baseline["tolerance"]
    before, now = baseline["guard_ratios"], run["guard_ratios"]
    lines, passed = [], True
    cpu_then, cpu_now = read_machine(baseline)["cpu"], read_machine(run)["cpu"]
    if cpu_then != cpu_now:
        lines.append(f"note: the baseline ran on {cpu_then}, this run on {cpu_now}; ratios depend "
                     "on the CPU: rerun --make-baseline on this machine to guard it")  # fmt: skip
    for name in [*before, *(n for n in now if n not in before)]:
        if name not in now or name not in before:
            where = "this run" if name not in now else "the baseline"
            lines.append(f"skip {name}: not in {where}")
            continue
        change = now[name] / before[name] - 1.0
        ok = change >= -tolerance
        passed = passed and ok
        lines.append(f"{'PASS' if ok else 'FAIL'} {name}: {now[name]:.2f} (baseline "
                     f"{before[name]:.2f}, {100 * change:+.0f} %; fails below "
                     f"-{100 * tolerance:.0f} %)")  # fmt: skip
    return lines, passed


@TABLES.register("latency_baseline")
def latency_baseline_table(results_dir: Path) -> str:
    """The committed guard baseline: its run, each model's default and fast times, and the
    guarded ratios with the tolerance."""
    data = load_results(results_dir, BASELINE_FILE)
    rows = [[name, *(ms_iqr(modes.get(m)) for m in (*GUARD_MODES, "official"))]
            for name, modes in data["models"].items()]  # fmt: skip
    table = markdown_table(["model", "default ms [IQR]", "fast ms [IQR]", "official ms [IQR]"],
                           rows)  # fmt: skip
    ratios = markdown_table(
        ["guarded ratio (reference ms / default ms)", "baseline", "fails below"],
        [[name, f"{value:.2f}", f"{value * (1 - data['tolerance']):.2f}"]
         for name, value in data["guard_ratios"].items()],
    )  # fmt: skip
    return run_line(data) + table + "\n" + ratios
