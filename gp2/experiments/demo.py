"""The demo experiment of ``scripts/train.py``: a run plus baselines that differ only in the loss,
and a table comparing them on the eval sets (docs/design.md §7, §9).

It runs only for a config file with a ``demo:`` section: :func:`load_experiment` takes that
section off the tree and validates it here, as strictly as the core sections, and the core
config is built from the rest (the training core knows no demo). With ``parallel`` the runs
train side by side, one process each (``train.num_threads`` threads per process), so the
2-core default demo trains both models in the time of one. The demo writes
``<run_dir>/demo_results.json`` and checks its optional targets as PASS/FAIL lines.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shlex
import signal
import sys
import time
from concurrent.futures import CancelledError
from pathlib import Path
from typing import Any

import torch

from gp2.bench.machine import machine
from gp2.config import Config, from_dict, load_tree, section_from_dict, with_overrides
from gp2.data import build_dataset
from gp2.engine.summary import format_summary as format_run_summaries
from gp2.engine.tasks import build_task
from gp2.engine.trainer import Trainer, build_eval_sets
from gp2.evaluation import evaluate_model
from gp2.experiments.parallel import TaskStopped, spawn_pool
from gp2.experiments.sealed import provenance, scored_before, split_spec, utc_now
from gp2.fileio import write_json
from gp2.models import load_model
from gp2.structures import Alignment

# (section, metric) columns of the table: scale-only geometry, structure alone (scale and shift
# in disparity), and the two metrics that isolate the disparity shift (docs/design.md §6).
COLUMNS = (
    (Alignment.SCALE.value, "delta1_err"),
    (Alignment.SCALE.value, "rel"),
    (Alignment.SCALE_SHIFT.value, "delta1_err"),
    ("extra", "shift_cost"),
    ("extra", "scale_right_angle_err_deg"),
)
# demo_results.json names of the table's metrics (its schema).
RESULT_KEYS = {
    "scale_delta1_err": (Alignment.SCALE.value, "delta1_err"),
    "scale_shift_delta1_err": (Alignment.SCALE_SHIFT.value, "delta1_err"),
    "shift_cost": ("extra", "shift_cost"),
    "scale_right_angle_err_deg": ("extra", "scale_right_angle_err_deg"),
}


@dataclasses.dataclass(frozen=True, kw_only=True)
class DemoConfig:
    """Extra runs that ``scripts/train.py`` trains the same way, for a side-by-side table."""

    compare: tuple[str, ...] = ()
    """Loss names; each trains a baseline in run_dir/<loss> with only the loss changed."""
    reference: str | None = None
    """Loss of the reference run, in run_dir/<loss>: the same scenes, every one served as UTS
    (``uts_ratio: 1`` on each training set), e.g. ``uts_only``: geometry-preserving by
    construction, so its shift cost is what a model that keeps geometry scores."""
    parallel: bool = False
    """Train the runs at the same time, one process each."""
    test: str | None = None
    """A sealed test split of ``docs/results/sealed_splits.json`` (e.g. ``rooms_indoor``): each
    run's last.pt is scored on it after training, and the checks read that table. None: the
    checks read the last in-training validation (``eval.sets``, split val)."""
    rescore: bool = False
    """With ``test``: score finished runs on it again (after a change of metric) and rewrite
    the record, which keeps the split's first scoring time (``first_scored_utc``)."""
    max_scale_delta1_err: float | None = None
    """Target: the main run's scale-only delta1 error is at most this."""
    max_scale_shift_delta1_err: float | None = None
    """Target: the main run's scale-and-shift (structure) delta1 error is at most this."""
    max_shift_cost_ratio_to_reference: float | None = None
    """Target: the main run's shift cost is at most this many times the reference's."""
    min_shift_cost_ratio: float | None = None
    """Target: each ``compare`` baseline's shift cost is at least this many times the main
    run's."""
    seed_spread: str | None = None
    """A results JSON of the UTS-ratio ablation (``docs/results/*.json``): its per-cell seed
    std tells whether the demo's scale-only gap exceeds seed noise and whether its structure
    difference stays inside it."""
    seed_cells: dict[str, str] = dataclasses.field(default_factory=dict)
    """Run label -> the ablation cell whose seed std applies to it (e.g. gp2 -> gp2_r0.2)."""


CLAIM = "demo"  # its record in docs/results/sealed_splits.json
SECTION = "demo"


def load_experiment(
    name_or_path: str | Path, overrides: list[str] | tuple[str, ...] = ()
) -> tuple[Config, DemoConfig | None]:
    """The core config of ``name_or_path`` and, when the file has a ``demo:`` section, that
    section validated (an unknown key or a wrong type is a ``ConfigError`` naming it)."""
    tree, origins = load_tree(name_or_path, overrides)
    section = tree.pop(SECTION, None)
    cfg = from_dict(tree, origins)
    if section is None:
        return cfg, None
    return cfg, section_from_dict(section, DemoConfig, SECTION)


def run_configs(cfg: Config, demo: DemoConfig) -> dict[str, Config]:
    """``{label: config}``: the main run, then one baseline per ``demo.compare`` loss (same
    everything but the loss, in ``run_dir/<loss>``), then the reference run (every scene
    served as UTS) when ``demo.reference`` names its loss."""
    configs = {cfg.loss.name: cfg}
    for loss_name in demo.compare:
        overrides = [
            f"loss.name={loss_name}",
            "loss.options={}",
            f"train.run_dir={Path(cfg.train.run_dir) / loss_name}",
        ]
        if demo.parallel:  # one progress bar on the console: the main run's
            overrides.append("train.progress=false")
        configs[loss_name] = with_overrides(cfg, overrides)
    if demo.reference is not None:
        overrides = [
            f"loss.name={demo.reference}",
            "loss.options={}",
            f"train.run_dir={Path(cfg.train.run_dir) / demo.reference}",
            *(f"data.train.{i}.options.uts_ratio=1.0" for i in range(len(cfg.data.train))),
        ]
        if demo.parallel:
            overrides.append("train.progress=false")
        configs[demo.reference] = with_overrides(cfg, overrides)
    return configs


def fit(cfg: Config) -> dict[str, Any]:
    """``Trainer(cfg).fit()``, in a pool worker or here."""
    return Trainer(cfg).fit()


def run_experiment(cfg: Config, demo: DemoConfig) -> dict[str, dict[str, Any]]:
    """Train the main run and every baseline; returns ``{run label: fit summary}`` and writes
    ``<run_dir>/demo_results.json`` when the runs were evaluated (and not all of them had
    finished before: a finished run re-run changes nothing). With ``demo.test`` each finished
    run is then scored on that sealed test split (``test_metrics`` in its summary)."""
    start = time.perf_counter()
    configs = run_configs(cfg, demo)
    if demo.parallel and len(configs) > 1:
        results = _fit_in_parallel(configs)
    else:
        results = {}
        for label, run_cfg in configs.items():
            results[label] = fit(run_cfg)
            if results[label]["interrupted"]:
                break
    # A rerun of finished runs changes nothing, unless their results file was never written
    # (an error after training): then it completes it.
    record_path = Path(cfg.train.run_dir) / "demo_results.json"
    rerun = all(r.get("finished_before") for r in results.values())
    skip = rerun and record_path.is_file() and not (demo.rescore and demo.test is not None)
    finished = not any(r.get("interrupted") for r in results.values())
    scored_utc, earlier = None, scored_before(record_path, "evaluation", "sealed")
    if cfg.task.name == "depth" and demo.test is not None and finished and not skip:
        scored_utc = utc_now()
        for label, run_cfg in configs.items():
            results[label]["test_metrics"] = score_on_sealed(run_cfg, demo.test)
            if rerun and demo.rescore:  # the validation rows too, under the same metrics
                results[label]["metrics"] = validate_again(run_cfg)
    # The demo's schema holds depth metrics; other tasks' summaries print as they are.
    evaluated = all(r["metrics"] or r.get("test_metrics") for r in results.values())
    if cfg.task.name == "depth" and evaluated and not skip:
        record = {
            "runs": demo_results(results),
            "evaluation": evaluation_record(cfg, demo, scored_utc, earlier),
            "printed": format_results(results, demo),
            "command": shlex.join(["python", *sys.argv]),
            "wall_time_s": time.perf_counter() - start,
            "completed_from_finished_runs": rerun,
            "rescored": rerun and demo.rescore,
            "machine": machine(),
            "date": utc_now(),
        }
        write_json(record_path, record)
    return results


def score_on_sealed(cfg: Config, split_name: str) -> dict[str, dict[str, Any]]:
    """``{"test:<split>": summary}``: the run's last.pt scored on the whole sealed split (its
    scenes rendered from the spec in ``docs/results/sealed_splits.json``, with geometry)."""
    spec = split_spec(split_name)
    options = {key: spec[key] for key in ("num", "size", "seed", "kinds", "preset")}
    dataset = build_dataset(spec["dataset"], None, spec["split"], geometry=True, **options)
    model = load_model(Path(cfg.train.run_dir) / "last.pt")
    summary = evaluate_model(
        model, dataset, "synthetic", device="cpu", progress=False, short_side=cfg.eval.short_side
    )
    return {f"test:{split_name}": summary}


def validate_again(cfg: Config) -> dict[str, Any]:
    """The run's last.pt scored on its ``eval.sets`` as the trainer's last validation scored
    it, with the metrics of now."""
    model = load_model(Path(cfg.train.run_dir) / "last.pt").eval()
    return build_task(cfg).validate(model, build_eval_sets(cfg), torch.device("cpu"))


def evaluation_record(
    cfg: Config, demo: DemoConfig, scored_utc: str | None, earlier: list[str] = ()
) -> dict[str, Any]:
    """What scored the table: the sealed test split (its seed, the frozen commit, when it was
    first and last scored, ``earlier`` the times an earlier record holds) or, without
    ``demo.test``, the in-training validation sets."""
    validation = [{"name": s.name, "split": s.split, "options": s.options} for s in cfg.eval.sets]
    record: dict[str, Any] = {"validation_sets": validation, "table_split": "val"}
    if demo.test is not None:
        record["table_split"] = f"test:{demo.test}"
        record["sealed"] = provenance(CLAIM, [*earlier, *([scored_utc] if scored_utc else [])])
    return record


def _fit_in_parallel(configs: dict[str, Config]) -> dict[str, dict[str, Any]]:
    """Every run in its own process (``gp2.experiments.parallel``). A SIGTERM/SIGINT reaches
    each run, which saves and stops; this process waits for all of them and prints each one's
    state. A run's error is raised once every run has ended."""
    errors: list[BaseException] = []
    results: dict[str, dict[str, Any]] = {}
    with spawn_pool(len(configs)) as pool:
        futures = {label: pool.submit(fit, c) for label, c in configs.items()}
        for label, future in futures.items():
            try:
                results[label] = future.result()
            except (TaskStopped, CancelledError) as stop:
                signum = getattr(stop, "signum", None) or pool.stop_signal or signal.SIGTERM
                results[label] = _not_started(configs[label], signum)
            except Exception as error:  # the other runs still end (and save) first
                errors.append(error)
                results[label] = {"error": error, "run_dir": configs[label].train.run_dir}
    stopped = pool.stop_signal or next(
        (r["signal"] for r in results.values() if r.get("signal")), None
    )
    if stopped:
        print(f"{signal.Signals(stopped).name}: every run has stopped")
        for label, result in results.items():
            print(f"  {label}: {_run_state(result)}")
    if errors:
        raise errors[0]
    return results


def _not_started(cfg: Config, signum: int) -> dict[str, Any]:
    """The summary of a run stopped before its first step (nothing new to save)."""
    return {
        "run_dir": cfg.train.run_dir, "step": None, "max_steps": cfg.train.max_steps,
        "interrupted": True, "signal": int(signum), "metrics": {}, "not_started": True,
    }  # fmt: skip


def _run_state(result: dict[str, Any]) -> str:
    if "error" in result:
        return f"failed: {result['error']}"
    if result.get("not_started"):
        return f"stopped before training began (run_dir {result['run_dir']})"
    if result.get("interrupted"):
        return (
            f"stopped at step {result['step']} of {result['max_steps']}, saved "
            f"{result['checkpoint']}; run the same command to resume"
        )
    return f"finished at step {result['step']} of {result['max_steps']} ({result['run_dir']})"


def format_summary(results: dict[str, dict[str, Any]], cfg: Config, demo: DemoConfig) -> str:
    """What ``scripts/train.py`` prints after the demo's runs: the comparison table for a depth
    run, the training summary of any other task (e.g. the PCM's focal and shift errors)."""
    if cfg.task.name == "depth":
        return format_results(results, demo)
    return format_run_summaries(results)


def _value(result: dict[str, Any], section: str, metric: str) -> float:
    return _float(result.get(section, {}).get(metric))


def _float(value: Any) -> float:
    return float("nan") if value is None else float(value)


def _table_metrics(summary: dict[str, Any]) -> dict[str, Any]:
    """The eval set the table's checks read: the sealed test split when scored, else the
    first in-training validation set."""
    return next(iter((summary.get("test_metrics") or summary["metrics"]).values()))


def demo_results(results: dict[str, dict[str, Any]]) -> dict[str, dict[str, float]]:
    """``{run: {scale_delta1_err, scale_shift_delta1_err, shift_cost, scale_right_angle_err_deg,
    seconds}}`` on the sealed test split when it was scored, else on the first eval set (the
    ``runs`` of ``demo_results.json``)."""
    out = {}
    for label, summary in results.items():
        first = _table_metrics(summary)
        out[label] = {key: _value(first, *column) for key, column in RESULT_KEYS.items()}
        out[label]["seconds"] = _float(summary.get("seconds"))
    return out


def format_results(results: dict[str, dict[str, Any]], demo: DemoConfig | None = None) -> str:
    """The table (one row per run and eval set: the in-training validation, then the sealed
    test split) and, with ``demo``, its target checks on the test split.

    Scale-only columns measure geometry up to scale; the scale-and-shift delta1 beside them
    measures structure alone, so the gap between the two is what the unknown disparity shift
    costs; the shift cost measures the part of the scale-only error a shift removes (median
    over images; 0 = geometry preserved, and 0 for a constant prediction too: read it beside
    delta1 and the reference's)."""
    lines = [
        "lower is better; scale = scale-only alignment (geometry up to scale), scale_shift = "
        "scale and shift in disparity (structure only), shift = shift cost (median), "
        "angle = right-angle error (deg):"
    ]
    titles = ["scale delta1", "scale rel", "scale_shift delta1", "shift", "angle"]
    lines.append(
        f"{'run':<12}{'eval set':<19}{'steps':>6}{'min':>6}" + "".join(f"{t:>19}" for t in titles)
    )
    for label, summary in results.items():
        minutes = _float(summary.get("seconds")) / 60
        sets = {**summary["metrics"], **summary.get("test_metrics", {})}
        for set_name, result in sets.items():
            cells = "".join(f"{_value(result, *column):>19.4f}" for column in COLUMNS)
            lines.append(f"{label:<12}{set_name:<19}{summary['step']:>6}{minutes:>6.1f}" + cells)
    if demo is not None and all(r["metrics"] or r.get("test_metrics") for r in results.values()):
        where = "the sealed test split" if demo.test else "the validation set"
        lines.append(f"checks on {where}:")
        lines += target_checks(demo_results(results), demo)
    return "\n".join(lines)


def target_checks(table: dict[str, dict[str, float]], demo: DemoConfig) -> list[str]:
    """PASS/FAIL lines for the demo's targets: the absolute delta1 targets of the main run,
    its shift cost against the reference's, each baseline's shift cost against the main run's,
    and, with the ablation's seed spread, whether each scale-only gap exceeds it and each
    structure difference stays inside it (SKIP without that file)."""
    main = next(iter(table))
    baselines = [label for label in table if label not in (main, demo.reference)]
    lines = []

    def check(ok: bool, text: str) -> None:
        lines.append(f"{'PASS' if ok else 'FAIL'}: {text}")

    row = table[main]
    if demo.max_scale_delta1_err is not None:
        value = row["scale_delta1_err"]
        check(
            value <= demo.max_scale_delta1_err,
            f"{main} scale-only delta1 err {value:.4f} <= {demo.max_scale_delta1_err}",
        )
    if demo.max_scale_shift_delta1_err is not None:
        value = row["scale_shift_delta1_err"]
        check(
            value <= demo.max_scale_shift_delta1_err,
            f"{main} scale_shift delta1 err {value:.4f} <= {demo.max_scale_shift_delta1_err}",
        )
    limit = demo.max_shift_cost_ratio_to_reference
    if limit is not None and demo.reference in table:
        ref = table[demo.reference]["shift_cost"]
        check(
            row["shift_cost"] <= limit * ref,
            f"{main} shift cost {row['shift_cost']:.5f} <= {limit} x {demo.reference}'s "
            f"{ref:.5f} = {limit * ref:.5f}",
        )
    stds = seed_stds(demo)
    for other in baselines:
        if demo.min_shift_cost_ratio is not None:
            ratio = _ratio(table[other]["shift_cost"], row["shift_cost"])
            check(
                ratio >= demo.min_shift_cost_ratio,
                f"{other} shift cost is {ratio:.2f}x {main}'s (>= {demo.min_shift_cost_ratio}x)",
            )
        lines += seed_spread_checks(table, main, other, stds)
    return lines


def _ratio(value: float, base: float) -> float:
    """``value / base``; inf for a positive value over a zero base (NaN for 0 / 0)."""
    if base == 0:
        return math.inf if value > 0 else math.nan
    return value / base


def seed_stds(demo: DemoConfig) -> dict[str, dict[str, float]]:
    """``{run label: {table key: seed std}}`` of the scale-only and the structure delta1 error
    from ``demo.seed_spread`` (its indoor test split); empty when no file is named or it does
    not exist yet."""
    if demo.seed_spread is None or not Path(demo.seed_spread).is_file():
        return {}
    cells = json.loads(Path(demo.seed_spread).read_text(encoding="utf-8"))["cells"]
    keys = ("scale_delta1_err", "scale_shift_delta1_err")
    return {
        label: {key: cells[cell]["metrics"]["indoor"][key]["std"] for key in keys}
        for label, cell in demo.seed_cells.items()
        if cell in cells
    }


def seed_spread_checks(
    table: dict[str, dict[str, float]], main: str, other: str, stds: dict[str, dict[str, float]]
) -> list[str]:
    """Two lines: the scale-only gap ``other - main`` must exceed twice the std of a difference
    of two single runs (from the ablation's per-seed std), and the structure (scale_shift)
    difference must stay inside twice its own; SKIP lines without the seed spread."""
    if main not in stds or other not in stds:
        return [f"SKIP: the gaps {other} - {main} against the seed spread (no ablation results)"]
    lines = []
    for key, name, beyond in (
        ("scale_delta1_err", "scale-only", True),
        ("scale_shift_delta1_err", "structure (scale_shift)", False),
    ):
        gap = table[other][key] - table[main][key]
        spread = math.hypot(stds[main][key], stds[other][key])  # std of a difference of two runs
        outside = abs(gap) > 2 * spread
        relation = "beyond" if beyond else "within"
        lines.append(
            f"{'PASS' if outside == beyond else 'FAIL'}: the {name} gap {other} - {main} = "
            f"{gap:+.4f} is {relation} 2x the seed spread of a single-run difference "
            f"({2 * spread:.4f}, from the ablation's per-seed std)"
        )
    return lines
