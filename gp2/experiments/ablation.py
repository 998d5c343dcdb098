"""The paper's UTS-ratio ablation (docs/design.md §9): run plan, training, scoring, claims, outputs.

``scripts/ablation_uts_ratio.py`` is its command line (it documents the runs); this module holds
the pieces, so tests and other experiments can plan, score and check runs without it.
"""

from __future__ import annotations

import dataclasses
import datetime
import functools
import json
import math
import time
import warnings
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from gp2.bench.machine import machine
from gp2.config import Config, from_dict, load_config, to_dict
from gp2.data import build_dataset
from gp2.engine.trainer import Trainer
from gp2.errors import ConfigError, TrainingError
from gp2.evaluation import evaluate_model, evaluate_predictions
from gp2.evaluation.metrics import METRICS, MIN_VALID_PIXELS, mean_over_images
from gp2.evaluation.plot import line_plot
from gp2.evaluation.pointcloud import depth_to_points, render_points, write_ply
from gp2.evaluation.protocols import protocol_for
from gp2.evaluation.report import side_by_side, write_png
from gp2.evaluation.scoring import MEDIAN_COLUMNS, ScoredSample, planarity_row
from gp2.evaluation.statistics import paired_difference
from gp2.experiments.parallel import spawn_pool
from gp2.experiments.sealed import (
    DEVELOPMENT_SPLIT,
    SEALED_SPLIT,
    split_spec,
    utc_now,
)
from gp2.experiments.sealed import provenance as sealed_provenance
from gp2.fileio import write_json
from gp2.models import load_model
from gp2.structures import Alignment, Sample

BASE_CONFIG = "ablation_synthetic_uts_ratio"
# Two-sided p below which a paired difference counts as a "beats" or an "improves".
SIGNIFICANCE = 0.05
CLAIM = "ablation"  # its record in docs/results/sealed_splits.json
# Per-image columns summarised per cell, under their own names (scale_*: scale-only alignment,
# scale_shift_*: scale and shift in disparity). point_rel is left out: with the true intrinsics
# it equals rel exactly.
REPORTED = (
    "scale_delta1_err", "scale_rel", "scale_point_rmse", "scale_planarity",
    "scale_normal_err_deg", "scale_shift_delta1_err", "shift_cost", "scale_right_angle_err_deg",
    "log_slope", "power_delta1_err",
)  # fmt: skip
# The names ablation results used before they took the columns' own names.
LEGACY_SUMMARY_KEYS = {
    "delta1_err": "scale_delta1_err", "rel": "scale_rel", "point_rmse": "scale_point_rmse",
    "planarity": "scale_planarity", "normal_err_deg": "scale_normal_err_deg",
    "structure_delta1_err": "scale_shift_delta1_err",
    "right_angle_err_deg": "scale_right_angle_err_deg",
}  # fmt: skip
# Training scenes the layout prior (the per-pixel mean log depth) is fitted on.
PRIOR_SCENES = 1000
# Summarised by their median over images too (the slope of a nearly flat room is noisy).
MEDIAN_EXTRA = ("log_slope",)


@dataclasses.dataclass(frozen=True)
class Budget:
    """How much to train and test: the knobs that decide whether the run is in the regime."""

    ratios: tuple[float, ...]
    steps: int
    num_train: int
    num_test: int
    size: tuple[int, int]
    batch_size: int
    preset: str
    domain_shift: bool
    seeds: tuple[int, ...] = (0, 1, 2)
    workers: int = 2
    domain_ratio: float = 0.2


# Sized for the slower of the 2-core CPUs this project runs on (an AMD EPYC VM: unet_small at
# 32 px takes ~120 ms per step with two trainings side by side, against ~65 ms on the Intel VM
# the demo's recipe was first measured on). FULL is 8 cells (3 ratios x 2 methods, UTSS-only,
# the domain shift) x 3 seeds = 24 runs of 2500 steps, two at a time (~70 min there); QUICK is 5
# cells x 3 seeds = 15 runs of 300 steps (~6 min there), a smoke test of the machinery only.
FULL = Budget((0.1, 0.2, 1.0), 2500, 10000, 100, (32, 32), 12, "simple", True)
QUICK = Budget((0.2, 1.0), 300, 3000, 60, (32, 32), 12, "simple", False)


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One training run: its name, method, UTS ratio, loss and mixture."""

    name: str
    method: str
    ratio: float | None
    loss: str
    datasets: tuple[dict[str, Any], ...]


# --- data ----------------------------------------------------------------------------------


def synthetic_entry(budget: Budget, split: str, num: int, seed: int, kinds: tuple[str, ...]):
    """A procedural ``data.train`` entry (or eval set entry): scenes rendered once per process
    and kept in memory (``cache``), so no files are written."""
    options = {
        "num": num, "size": list(budget.size), "seed": seed, "kinds": list(kinds),
        "preset": budget.preset, "geometry": split != "train", "cache": split == "train",
    }  # fmt: skip
    return {"name": "synthetic", "split": split, "options": options}


def plan_runs(budget: Budget, train: dict[str, Any], mixed: dict[str, Any] | None) -> list[RunSpec]:
    """The runs of the ablation: GP² and UTS-only per ratio, UTSS-only once, and with a
    ``mixed`` (indoor + outdoor) set the domain shift: GP² on the indoor UTS share plus UTSS
    ``mixed`` scenes, against UTS-only on that indoor share."""

    def entry(spec: dict[str, Any], **options) -> dict[str, Any]:
        return {**spec, "options": {**spec.get("options", {}), **options}}

    runs = []
    for r in budget.ratios:
        gp2 = entry(train, uts_ratio=r, part="all")
        runs.append(RunSpec(f"gp2_r{r:g}", "gp2", r, "gp2", (gp2,)))
        uts = entry(train, uts_ratio=r, part="uts")
        runs.append(RunSpec(f"uts_only_r{r:g}", "uts_only", r, "uts_only", (uts,)))
    runs.append(
        RunSpec("utss_only", "utss_only", None, "utss_only", (entry(train, supervision="utss"),))
    )
    if mixed is not None:
        r = budget.domain_ratio
        uts_indoor = entry(train, uts_ratio=r, part="uts")
        # Weights proportional to the parts' sizes: each scene is drawn equally often, so the UTS
        # part is r x num_train of (1 + r) x num_train draws, not half of them.
        utss_mixed = {**entry(mixed, supervision="utss"), "weight": 1.0 / r}
        runs.append(RunSpec("shift_gp2", "gp2", r, "gp2", (uts_indoor, utss_mixed)))
        runs.append(RunSpec("shift_uts_only", "uts_only", r, "uts_only", (uts_indoor,)))
    return runs


# --- training and scoring ------------------------------------------------------------------


def run_config(
    spec: RunSpec, out: Path, budget: Budget, model: str, overrides: list[str], seed: int = 0
) -> Config:
    """The validated config of ``spec`` trained with ``seed``: the base config with this run's
    data, loss and budget, in ``out/<run>/seed<seed>``; warm-up is a tenth of the steps."""
    tree = to_dict(load_config(BASE_CONFIG, overrides))
    tree["data"]["train"] = [dict(d) for d in spec.datasets]
    tree["data"]["crop_size"] = list(budget.size)
    if any(d["name"] != "synthetic" for d in spec.datasets):
        # Real photos (NYU raw: 640x480) are brought to the crop's scale before cropping.
        tree["data"]["transform"]["resize_shorter"] = min(budget.size)
    tree["loss"]["name"] = spec.loss
    tree["model"]["name"] = model
    tree["optim"]["warmup_steps"] = budget.steps // 10
    tree["train"].update(
        max_steps=budget.steps,
        batch_size=budget.batch_size,
        seed=seed,
        run_dir=str(out / spec.name / f"seed{seed}"),
    )
    return from_dict(tree)


def power_law_row(scored: ScoredSample) -> dict[str, float | None]:
    """Row hook: the depth-range distortion of a prediction. ``log_slope`` is the least-squares
    slope k of ``log depth_pred`` on ``log depth_gt`` over the valid pixels (1 = range kept,
    < 1 = compressed, > 1 = stretched; the scale-only alignment leaves it unchanged);
    ``power_delta1_err`` is the delta1 error after the best power law ``depth_gt ~ c *
    depth_pred^a`` (least squares in log depth): what the error would be if only the range
    were wrong. None with fewer than 3 valid pixels or a flat true depth."""
    valid = scored.valid
    log_gt = torch.log(scored.depth_gt[valid].double())
    log_pred = torch.log(scored.aligned[Alignment.SCALE][valid].double())
    if log_gt.numel() < 3 or float(log_gt.var()) <= 1e-12:
        return {"log_slope": None, "power_delta1_err": None}
    x, y = log_gt - log_gt.mean(), log_pred - log_pred.mean()
    slope = float((x * y).sum() / (x * x).sum())
    spread = float((y * y).sum())
    gain = float((x * y).sum()) / spread if spread > 0 else 0.0
    aligned = torch.ones_like(scored.depth_gt)
    aligned[valid] = torch.exp(gain * y + log_gt.mean()).to(aligned.dtype)
    delta = float(METRICS.get("delta1_err")(aligned, scored.depth_gt, valid)[0])
    return {"log_slope": slope, "power_delta1_err": delta}


def evaluate_run(run_dir: Path, test_sets: dict[str, Dataset], short_side: int) -> dict[str, Any]:
    """Scale-only metrics, point-cloud errors and planarity of a run's last.pt on each test set
    (under its own protocol) and on all of them together (means over images with > 10 valid
    pixels). Planarity needs the synthetic ``plane_id``; other datasets score without it."""
    model = load_model(run_dir / "last.pt").eval()
    rows_by_set: dict[str, list[dict[str, Any]]] = {}
    for set_name, dataset in test_sets.items():
        result = evaluate_model(
            model,
            dataset,
            protocol_for(dataset),
            device="cpu",
            progress=False,
            short_side=short_side,
            return_rows=True,
            row_hooks=[planarity_row, power_law_row],
        )
        rows_by_set[set_name] = result["rows"]
    # Per-image scores beside the checkpoint, for paired per-scene comparisons later.
    per_image = {name: [_kept(row) for row in rows] for name, rows in rows_by_set.items()}
    write_json(run_dir / "scores.json", per_image)
    rows_by_set["all"] = [row for rows in rows_by_set.values() for row in rows]
    return {name: summarize_rows(rows) for name, rows in rows_by_set.items()}


def _kept(row: dict[str, Any]) -> dict[str, Any]:
    keep = ("id", "num_valid", "scale_delta1_err", "scale_shift_delta1_err", "shift_cost",
            "log_slope", "power_delta1_err", "scale_right_angle_err_deg")  # fmt: skip
    return {key: row.get(key) for key in keep}


def summarize_rows(rows: list[dict[str, Any]]) -> dict[str, float | None]:
    """Each :data:`REPORTED` column over the scored images, under its own name: the mean, or
    the median for the median columns; ``scale_shift_delta1_err - scale_delta1_err`` is what
    the unknown disparity shift costs."""
    summary = {}
    for name in REPORTED:
        pairs = [(r[name], r["num_valid"]) for r in rows if r.get(name) is not None]
        if name in MEDIAN_COLUMNS or name in MEDIAN_EXTRA:
            scored = [v for v, n in pairs if n > MIN_VALID_PIXELS]
            summary[name] = float(np.median(scored)) if scored else None
        else:
            summary[name] = mean_over_images([v for v, _ in pairs], [n for _, n in pairs])
    summary["num_samples"] = len(rows)
    return summary


def score_rows(predict, test_sets: dict[str, Dataset]) -> dict[str, Any]:
    """:func:`summarize_rows` of a fixed ``predict(samples) -> [log depth map]`` on each test
    set and on all of them: how a baseline without a network scores."""
    rows_by_set = {}
    for name, dataset in test_sets.items():
        rows_by_set[name] = evaluate_predictions(
            dataset, predict, "log_depth", protocol_for(dataset), progress=False,
            return_rows=True, row_hooks=[planarity_row, power_law_row],
        )["rows"]  # fmt: skip
    rows_by_set["all"] = [row for rows in rows_by_set.values() for row in rows]
    return {name: summarize_rows(rows) for name, rows in rows_by_set.items()}


def prior_baselines(data: Data, budget: Budget, num_fit: int = PRIOR_SCENES) -> dict[str, Any]:
    """Baselines that never look at the image, scored like the runs: a constant depth, and the
    per-pixel mean log depth of the first ``num_fit`` training scenes (the layout prior a
    network could learn without any geometry)."""
    train = dict(data.train, options={**data.train["options"], "num": num_fit, "cache": False})
    train["options"].pop("uts_ratio", None)
    fit_set = build_eval_set({**train, "options": {**train["options"], "geometry": False}})
    total = torch.zeros(budget.size, dtype=torch.float64)
    count = torch.zeros(budget.size, dtype=torch.float64)
    for i in range(len(fit_set)):
        sample = fit_set[i]
        valid = sample["mask"][0]
        total[valid] += torch.log(sample["target"][0][valid].double())
        count[valid] += 1
    mean_log = torch.where(count > 0, total / count.clamp_min(1), 0.0).float()
    tests = data.test_sets

    def constant(samples):
        return [torch.zeros(s["image"].shape[-2:]) for s in samples]

    def layout(samples):
        return [mean_log for _ in samples]

    return {
        "constant": {"what": "log depth 0 everywhere", "metrics": score_rows(constant, tests)},
        "mean_train_depth": {
            "what": f"per-pixel mean log depth of the first {num_fit} training scenes",
            "metrics": score_rows(layout, tests),
        },
    }


def renamed_legacy_keys(metrics: dict[str, dict], source: Path) -> dict[str, dict]:
    """``{test set: {name: value}}`` with the names of :data:`LEGACY_SUMMARY_KEYS` replaced by
    the columns' own, warning once per file that holds any."""
    renamed = {
        split: {LEGACY_SUMMARY_KEYS.get(k, k): v for k, v in values.items()}
        for split, values in metrics.items()
    }
    if renamed != metrics:
        warnings.warn(
            f"{source}: old ablation metric names (delta1_err, structure_delta1_err, ...) read as "
            f"scale_delta1_err, scale_shift_delta1_err, ...; rerun to rewrite it",
            stacklevel=2,
        )
    return renamed


def train_and_score(
    spec: RunSpec,
    cfg: Config,
    test_sets: dict[str, Dataset],
    short_side: int,
    rescore: bool = False,
) -> dict:
    """Train (resuming if interrupted) and score one run. A finished run's result.json is
    reused; with ``rescore`` its last.pt is scored again (after a change of metrics)."""
    run_dir = Path(cfg.train.run_dir)
    result_path = run_dir / "result.json"
    if result_path.is_file():
        result = json.loads(result_path.read_text())
        result["metrics"] = renamed_legacy_keys(result["metrics"], result_path)
        if rescore:
            result["metrics"] = evaluate_run(run_dir, test_sets, short_side)
            result.setdefault("scored_utc", []).append(utc_now())
            write_json(result_path, result)
        return result
    start = time.perf_counter()
    fit = Trainer(cfg).fit()
    if fit["interrupted"]:
        raise SystemExit(f"{spec.name} interrupted at step {fit['step']}; re-run to resume")
    result = {
        "name": spec.name,
        "method": spec.method,
        "ratio": spec.ratio,
        "seed": cfg.train.seed,
        "steps": fit["step"],
        "samples_per_s": fit["samples_per_s"],
        "metrics": evaluate_run(run_dir, test_sets, short_side),
        "seconds": time.perf_counter() - start,
        "scored_utc": [utc_now()],
    }
    write_json(result_path, result)
    return result


def build_eval_set(entry: dict[str, Any]) -> Dataset:
    """A test set from its ``{"name", "split", "root", "options"}`` entry."""
    return build_dataset(entry["name"], entry.get("root"), entry["split"], **entry["options"])


def _job(spec: RunSpec, cfg: Config, test_specs: dict[str, dict], short_side: int, rescore: bool):
    """One (run, seed) in a worker process; its test sets are built there from their entries."""
    test_sets = {name: build_eval_set(entry) for name, entry in test_specs.items()}
    return train_and_score(spec, cfg, test_sets, short_side, rescore)


def train_all(
    runs: list[RunSpec], data: Data, out: Path, budget: Budget, model: str, **options: Any
) -> dict[str, dict]:
    """Train and score every run once per seed, ``budget.workers`` at a time (one process
    each), and summarise each cell over its seeds. A run whose loss and mixture equal an
    earlier run's shares its result. ``options``: ``overrides``, ``rescore``."""
    trained: dict[str, str] = {}  # what a run trains on (loss + mixture) -> the run that did
    jobs, aliases = [], {}
    for spec in runs:
        recipe = json.dumps([spec.loss, spec.datasets], sort_keys=True)
        if recipe in trained:  # e.g. shift_uts_only trains exactly what uts_only_r0.2 does
            aliases[spec.name] = trained[recipe]
            continue
        trained[recipe] = spec.name
        for seed in budget.seeds:
            cfg = run_config(spec, out, budget, model, options.get("overrides", []), seed)
            jobs.append((spec, cfg))
    args = (data.test_specs, min(budget.size), options.get("rescore", False))
    per_seed: dict[str, list[dict]] = {}
    failed = []
    with spawn_pool(budget.workers) as pool:
        futures = [(spec, cfg, pool.submit(_job, spec, cfg, *args)) for spec, cfg in jobs]
        for i, (spec, cfg, future) in enumerate(futures, start=1):
            where = f"[{i}/{len(futures)}] {spec.name} seed {cfg.train.seed}"
            try:
                per_seed.setdefault(spec.name, []).append(future.result())
            except Exception as error:  # the others still finish; their results are reused
                failed.append(f"{where}: {type(error).__name__}: {error}")
                print(f"{where} FAILED: {error}", flush=True)
                continue
            print(where, flush=True)
    if failed:
        raise TrainingError(
            f"{len(failed)} of {len(futures)} runs failed (the others are saved and reused; "
            f"re-run the same command to retry): " + "; ".join(failed)
        )
    results = {
        spec.name: cell_summary(spec, per_seed[spec.name]) for spec in runs if spec.name in per_seed
    }
    for name, same in aliases.items():
        results[name] = {**results[same], "name": name, "same_as": same}
    return results


def cell_summary(spec: RunSpec, seeds: list[dict]) -> dict[str, Any]:
    """A cell over its seeds: ``metrics[split][metric]`` = {mean, std, n, values}, std the
    sample std over seeds (ddof 1; 0 for one seed)."""
    metrics: dict[str, dict[str, dict[str, Any]]] = {}
    for split, first in seeds[0]["metrics"].items():
        metrics[split] = {
            name: seed_stats([r["metrics"][split][name] for r in seeds])
            for name in first
            if name != "num_samples"
        }
    return {
        "name": spec.name, "method": spec.method, "ratio": spec.ratio,
        "seeds": [r["seed"] for r in seeds], "steps": seeds[0]["steps"],
        "seconds": [r.get("seconds") for r in seeds], "metrics": metrics,
        "scored_utc": [r.get("scored_utc") or [] for r in seeds],  # per seed, every scoring
    }  # fmt: skip


def seed_stats(values: list[float | None]) -> dict[str, Any]:
    """``{mean, std, n, values}`` over the finite values (mean and std None when none are)."""
    finite = [float(v) for v in values if v is not None and math.isfinite(v)]
    n = len(finite)
    if n == 0:
        return {"mean": None, "std": None, "n": 0, "values": values}
    mean = sum(finite) / n
    std = math.sqrt(sum((v - mean) ** 2 for v in finite) / (n - 1)) if n > 1 else 0.0
    return {"mean": mean, "std": std, "n": n, "values": values}


# --- the paper's claims --------------------------------------------------------------------


def _stat(results: dict[str, dict], name: str, split: str, metric: str = "scale_delta1_err"):
    """``(mean, standard error of the mean)`` of ``metric`` over a cell's seeds (NaN if absent)."""
    stats = results.get(name, {}).get("metrics", {}).get(split, {}).get(metric) or {}
    if stats.get("mean") is None:
        return math.nan, math.nan
    return float(stats["mean"]), float(stats["std"]) / math.sqrt(max(1, stats["n"]))


def paired(
    results: dict[str, dict], first: str, second: str, split: str, metric: str = "scale_delta1_err"
) -> dict[str, Any] | None:
    """The paired t test of ``first - second`` over the training seeds both cells have (a seed
    fixes initialisation and sampling, so the cells of one seed are paired), on ``metric`` of
    test set ``split``; None when a cell or its values are missing."""
    values = []
    for name in (first, second):
        cell = results.get(name, {})
        stats = cell.get("metrics", {}).get(split, {}).get(metric)
        if not stats:
            return None
        values.append(dict(zip(cell["seeds"], stats["values"])))
    seeds = [s for s in values[0] if s in values[1]]
    pairs = [(values[0][s], values[1][s]) for s in seeds]
    pairs = [(x, y) for x, y in pairs if x is not None and y is not None]
    if len(pairs) < 2:
        return None
    test = paired_difference([x for x, _ in pairs], [y for _, y in pairs])
    return {"first": first, "second": second, "metric": metric, **test}


def _t_text(test: dict[str, Any]) -> str:
    return (
        f"paired diff {test['mean']:+.4f}, t({test['df']}) = {test['t']:.2f}, p = {test['p']:.2g}"
    )


def _lower(test: dict[str, Any] | None) -> bool:
    """``first`` is lower than ``second`` at paired p < 0.05 (two-sided)."""
    return test is not None and test["mean"] < 0 and test["p"] < SIGNIFICANCE


def _mean(
    results: dict[str, dict], name: str, split: str, metric: str = "scale_delta1_err"
) -> float:
    return _stat(results, name, split, metric)[0]


def claim_checks(
    results: dict[str, dict], ratios: tuple[float, ...], split: str = "all"
) -> list[dict[str, Any]]:
    """The paper's claims as checks on test set ``split``: the ratio targets on the seed means,
    every "beats" or "improves" by the paired t test over seeds (two-sided p <
    :data:`SIGNIFICANCE`), and the range hypothesis for where UTSS-only wins. Each check holds
    its paired tests (``tests``: t, df, p, n); a check missing a run is left out."""
    m = functools.partial(_mean, results, split=split)
    t = functools.partial(paired, results, split=split)
    checks: list[tuple[str, bool, str, list[Any]]] = []
    g, u = m("gp2_r0.2"), m("uts_only_r1")
    test = t("gp2_r0.2", "uts_only_r1")
    checks.append((
        "GP² at 20 % UTS within 1.25x of UTS-only on 100 % UTS (scale-only delta1)",
        g <= 1.25 * u, f"{g:.4f} vs 1.25 x {u:.4f} = {1.25 * u:.4f}", [test],
    ))  # fmt: skip
    test = t("gp2_r0.2", "utss_only")
    checks.append((
        "GP² at 20 % UTS beats UTSS-only (scale-only delta1, paired p < 0.05)",
        _lower(test), f"{m('gp2_r0.2'):.4f} vs {m('utss_only'):.4f}", [test],
    ))  # fmt: skip
    test = t("gp2_r0.2", "utss_only", metric="scale_shift_delta1_err")
    checks.append((
        "GP² at 20 % UTS and UTSS-only learn the same structure (scale_shift delta1: no paired "
        "difference at p < 0.05; with 3 seeds, weak evidence of equality)",
        test is not None and not test["p"] < SIGNIFICANCE,
        f"{m('gp2_r0.2', metric='scale_shift_delta1_err'):.4f} vs "
        f"{m('utss_only', metric='scale_shift_delta1_err'):.4f}", [test],
    ))  # fmt: skip
    gs, us, rs = (m(n, metric="shift_cost") for n in ("gp2_r0.2", "utss_only", "uts_only_r1"))
    checks.append((
        "UTSS-only has at least 4x the shift cost of GP² at 20 % UTS",
        us >= 4 * gs, f"{us:.5f} vs 4 x {gs:.5f} = {4 * gs:.5f}",
        [t("utss_only", "gp2_r0.2", metric="shift_cost")],
    ))  # fmt: skip
    checks.append((
        "GP²'s shift cost at 20 % UTS within 1.25x of UTS-only's on 100 % UTS (the reference)",
        gs <= 1.25 * rs, f"{gs:.5f} vs 1.25 x {rs:.5f} = {1.25 * rs:.5f}",
        [t("gp2_r0.2", "uts_only_r1", metric="shift_cost")],
    ))  # fmt: skip
    wins = {r: t(f"gp2_r{r:g}", f"uts_only_r{r:g}") for r in ratios if r < 1.0}
    checks.append((
        "GP² beats UTS-only at every UTS ratio below 1.0 (paired p < 0.05 at each)",
        bool(wins) and all(_lower(w) for w in wins.values()),
        ", ".join(f"r={r:g}: {m(f'gp2_r{r:g}'):.4f} vs {m(f'uts_only_r{r:g}'):.4f}"
                  for r in wins),  # fmt: skip
        list(wins.values()),
    ))  # fmt: skip
    first, last = f"uts_only_r{ratios[-1]:g}", f"uts_only_r{ratios[0]:g}"
    curve = " -> ".join(f"{m(f'uts_only_r{r:g}'):.4f}" for r in ratios)
    if len(ratios) > 1:  # one ratio has no curve to improve along
        checks.append((
            "regime: UTS-only improves with more UTS data (last vs first ratio, paired p < 0.05)",
            _lower(t(first, last)), curve, [t(first, last)],
        ))  # fmt: skip
    if "shift_gp2" in results:
        test = t("shift_gp2", "shift_uts_only")
        checks.append((
            "domain shift: GP² with the new domain's UTSS data beats UTS-only on the indoor "
            "UTS share (paired p < 0.05)",
            _lower(test), f"{m('shift_gp2'):.4f} vs {m('shift_uts_only'):.4f}", [test],
        ))  # fmt: skip
    slope = t("gp2_r0.2", "utss_only", metric="log_slope")
    checks.append((
        "range hypothesis: the best power law (which undoes a compressed or stretched depth "
        "range) removes UTSS-only's advantage: GP² at 20 % UTS at most UTSS-only's power-law "
        "delta1 (seed means)",
        (test := t("gp2_r0.2", "utss_only", metric="power_delta1_err")) is not None
        and test["mean"] <= 0,
        f"power-law delta1 {m('gp2_r0.2', metric='power_delta1_err'):.4f} vs "
        f"{m('utss_only', metric='power_delta1_err'):.4f}; log-log slope "
        f"{m('gp2_r0.2', metric='log_slope'):.3f} vs {m('utss_only', metric='log_slope'):.3f}",
        [test, slope],
    ))  # fmt: skip
    out = []
    for claim, passed, detail, tests in checks:
        if None in tests or "nan" in detail:  # a run it rests on is missing
            continue
        text = "; ".join(f"{x['first']} - {x['second']} {x['metric']}: {_t_text(x)}" for x in tests)
        detail = f"{detail}; {text}; n = {tests[0]['n']}"
        out.append(
            {
                "claim": claim,
                "split": split,
                "passed": bool(passed),
                "detail": detail,
                "tests": tests,
            }
        )
    return out


# --- outputs -------------------------------------------------------------------------------


def write_figure(
    results: dict[str, dict], ratios: tuple[float, ...], path: Path, split: str = "all"
) -> Path:
    """delta1 error vs UTS ratio, one line per method, UTSS-only as a dashed reference."""

    def curve(method: str) -> list[float]:
        return [_stat(results, f"{method}_r{r:g}", split)[0] for r in ratios]

    series = {
        "GP2 (all data)": (ratios, curve("gp2")),
        "UTS-only (UTS part)": (ratios, curve("uts_only")),
    }
    utss = _stat(results, "utss_only", split)[0]
    hlines = {"UTSS-only": utss} if "utss_only" in results else {}
    return line_plot(
        path, series, title=f"Scale-only delta1.25 error, seed means, held-out {split}",
        xlabel="share of UTS data (log scale)", ylabel="delta1 err", log_x=True,
        hlines={k: v for k, v in hlines.items() if math.isfinite(v)},
    )  # fmt: skip


def point_cloud_pictures(
    out: Path, runs: dict[str, Path], dataset: Dataset, num: int, short_side: int
) -> list[Path]:
    """PLY files and one PNG per scene: ground truth | each run's scale-aligned prediction,
    all seen from the same virtual camera."""
    scenes: dict[str, dict[str, Any]] = {}  # sample id -> its sample and each run's alignment
    for name, run_dir in runs.items():

        def keep(scored: ScoredSample, name: str = name) -> dict[str, float | None]:
            scene = scenes.setdefault(scored.sample["id"], {"sample": scored.sample})
            scene[name] = (scored.aligned[Alignment.SCALE], scored.valid)
            return {}

        evaluate_model(
            load_model(run_dir / "last.pt").eval(),
            dataset,
            "synthetic",
            device="cpu",
            progress=False,
            max_samples=num,
            short_side=short_side,
            row_hooks=[keep],
        )
    return [
        scene_picture(out, i, scene["sample"], {name: scene[name] for name in runs})
        for i, scene in enumerate(scenes.values())
    ]


def scene_picture(out: Path, index: int, sample: Sample, aligned: dict[str, Any]) -> Path:
    """Scene ``index``: PLY files and a PNG of ground truth | each ``(depth, valid)`` of
    ``aligned`` as point clouds, framed on the ground truth's points."""
    image = sample["image"].permute(1, 2, 0).numpy()
    k = sample["intrinsics"].numpy()
    clouds = {"ground truth": depth_to_points(
        sample["target"][0].numpy(), k, sample["mask"][0].numpy(), image
    )}  # fmt: skip
    for name, (depth, valid) in aligned.items():
        clouds[name] = depth_to_points(depth[0, 0].numpy(), k, valid[0, 0].numpy(), image)
    centre = np.median(clouds["ground truth"][0], axis=0)
    extent = float(np.percentile(np.linalg.norm(clouds["ground truth"][0] - centre, axis=1), 95))
    panels = []
    for name, (points, colors) in clouds.items():
        write_ply(out / f"scene{index}_{name.replace(' ', '_')}.ply", points, colors)
        view = render_points(points, colors, (240, 320), center=centre, extent=extent)
        panel = np.ascontiguousarray(view[:, :, ::-1])
        cv2.putText(panel, name, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1)
        panels.append(panel)
    return write_png(out / f"scene{index}_pointclouds.png", side_by_side(panels))


# --- the whole ablation ------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Data:
    """Where the runs train and what scores them."""

    train: dict[str, Any]  # the training set's data.train entry
    mixed: dict[str, Any] | None  # the domain-shift UTSS set (indoor + outdoor), if any
    test_specs: dict[str, dict[str, Any]]  # name -> dataset entry, built where it is used
    synthetic: bool
    split: str = DEVELOPMENT_SPLIT  # what the test sets are: val, or the sealed test splits

    @property
    def test_sets(self) -> dict[str, Dataset]:
        return {name: build_eval_set(entry) for name, entry in self.test_specs.items()}


# Development scores on val with these base seeds (indoor, outdoor); final claims on the sealed
# test splits of docs/results/sealed_splits.json.
VAL_SEEDS = {"indoor": 1, "outdoor": 2}
SEALED_TEST_SPLITS = {"indoor": "rooms_indoor", "outdoor": "rooms_outdoor"}


def synthetic_data(budget: Budget, split: str = DEVELOPMENT_SPLIT) -> Data:
    """Procedural scenes with disjoint seeds: indoor training scenes, an indoor + outdoor UTSS
    set for the domain shift, and indoor and outdoor scenes to score on: split ``val``
    (development) or the sealed ``test`` splits (final claims; the budget must score them
    whole, as they were sealed)."""
    n_train, n_test = budget.num_train, budget.num_test
    train = synthetic_entry(budget, "train", n_train, 0, ("indoor",))
    mixed = synthetic_entry(budget, "train", n_train, 3, ("indoor", "outdoor"))
    if split not in (DEVELOPMENT_SPLIT, SEALED_SPLIT):
        raise ConfigError(f"--split must be {DEVELOPMENT_SPLIT} or {SEALED_SPLIT}, got {split!r}")
    tests = {}
    for kind in ("indoor", "outdoor"):
        seed = VAL_SEEDS[kind]
        if split == SEALED_SPLIT:
            spec = split_spec(SEALED_TEST_SPLITS[kind])
            asked = {"num": n_test, "size": list(budget.size), "preset": budget.preset}
            if any(spec[key] != value for key, value in asked.items()):
                raise ConfigError(
                    f"the sealed test split {SEALED_TEST_SPLITS[kind]} is {spec['num']} scenes "
                    f"at {spec['size']} ({spec['preset']}), this budget asks {asked}: score "
                    f"other budgets on --split {DEVELOPMENT_SPLIT}"
                )
            seed = spec["seed"]
        tests[kind] = synthetic_entry(budget, split, n_test, seed, (kind,))
    return Data(train, mixed if budget.domain_shift else None, tests, True, split)


def dataset_data(train: str, train_root: str | None, test: str, test_root: str | None) -> Data:
    """A real training set (e.g. NYU raw) and its test split."""
    tests = {test: {"name": test, "split": "test", "root": test_root, "options": {}}}
    return Data({"name": train, "root": train_root}, None, tests, False, "test")


def run_ablation(
    out: Path,
    budget: Budget,
    data: Data,
    model: str,
    *,
    pictures: int = 3,
    claim: str = CLAIM,
    **options: Any,
) -> str:
    """The whole ablation into ``out`` (results.json, uts_ratio.png, point clouds); returns
    the report :func:`format_report` prints. ``claim``: its record in the sealed-splits file
    (for a sealed split). ``options`` as in :func:`train_all`."""
    invocation = {"started_utc": utc_now(), "start": time.perf_counter()}
    results = train_all(
        plan_runs(budget, data.train, data.mixed), data, out, budget, model, **options
    )
    primary = "indoor" if data.synthetic else "all"
    splits = ("indoor", "outdoor") if data.synthetic else ("all",)
    checks = [c for split in splits for c in claim_checks(results, budget.ratios, split)]
    report = {
        "budget": dataclasses.asdict(budget),
        "model": model,
        "primary_test_set": primary,
        "evaluation": evaluation_record(data, results, claim),
        "machine": machine(),
        "wall": wall_record(out, invocation),
        "cells": results,
        "baselines": prior_baselines(data, budget) if data.synthetic else {},
        "checks": checks,
    }
    write_json(out / "results.json", report)
    write_figure(results, budget.ratios, out / "uts_ratio.png", primary)
    if data.synthetic and pictures > 0:
        pick = {"GP2 r=0.2": "gp2_r0.2", "UTSS-only": "utss_only"}
        chosen = {label: out / name / f"seed{budget.seeds[0]}" for label, name in pick.items()
                  if name in results}  # fmt: skip
        point_cloud_pictures(
            out / "pointclouds", chosen, data.test_sets["indoor"], pictures, min(budget.size)
        )
    return format_report(results, checks, primary, report["baselines"])


def evaluation_record(data: Data, results: dict[str, dict], claim: str = CLAIM) -> dict[str, Any]:
    """Which split scored the runs; for the sealed test splits, their seeds, the frozen commit
    and when they were first and last scored (the earliest and latest scoring of any run)."""
    record: dict[str, Any] = {"split": data.split, "test_sets": data.test_specs}
    if data.synthetic and data.split == SEALED_SPLIT:
        times = [t for cell in results.values() for t in _scorings(cell) if t]
        record["sealed"] = sealed_provenance(claim, times)
    return record


def _scorings(cell: dict[str, Any]) -> list[str]:
    """Every scoring time of a cell: per seed a list, or (files written before rescoring kept
    them) one time per seed."""
    times = cell.get("scored_utc", [])
    return [t for entry in times for t in (entry if isinstance(entry, list) else [entry])]


def wall_record(out: Path, invocation: dict[str, Any]) -> dict[str, Any]:
    """This invocation appended to ``out/invocations.json``, and the span from the first
    invocation's start to now: the wall time of the whole ablation, resumes included."""
    path = out / "invocations.json"
    history = json.loads(path.read_text()) if path.is_file() else []
    seconds = time.perf_counter() - invocation["start"]
    history.append({"started_utc": invocation["started_utc"], "seconds": round(seconds, 1)})
    write_json(path, history)
    first = datetime.datetime.fromisoformat(history[0]["started_utc"])
    now = datetime.datetime.now(datetime.timezone.utc)
    return {
        "first_started_utc": history[0]["started_utc"], "finished_utc": utc_now(),
        "span_s": round((now - first).total_seconds(), 1), "invocations": history,
    }  # fmt: skip


def format_report(
    results: dict[str, dict],
    checks: list[dict[str, Any]],
    split: str,
    baselines: dict[str, Any] | None = None,
) -> str:
    """The results table (mean ± std over seeds, every test set), the image-free baselines
    and the PASS/FAIL lines."""
    shown = REPORTED[:8]  # the geometry columns; the power-law ones are in the claims
    lines = [f"{'run':<16}{'test set':<10}" + "".join(f"{m[:18]:>19}" for m in shown)]
    for name, result in results.items():
        for set_name, metrics in result["metrics"].items():
            if set_name == "all" and len(result["metrics"]) > 2:
                continue
            cells = "".join(f"{_cell(metrics.get(m)):>19}" for m in shown)
            lines.append(f"{name:<16}{set_name:<10}{cells}")
    for name, baseline in (baselines or {}).items():
        for set_name, metrics in baseline["metrics"].items():
            if set_name == "all" and len(baseline["metrics"]) > 2:
                continue
            cells = "".join(f"{_number(metrics.get(m)):>19}" for m in shown)
            lines.append(f"{name[:15]:<16}{set_name:<10}{cells}")
    seeds = sorted({n for r in results.values() for n in [len(r.get("seeds", []))]})
    lines.append(
        f"mean ± std over {'/'.join(map(str, seeds))} seeds (baselines: one value); claims "
        "with paired t tests over seeds:"
    )
    for check in checks:
        status = "PASS" if check["passed"] else "FAIL"
        lines.append(f"{status} [{check['split']}]: {check['claim']} ({check['detail']})")
    return "\n".join(lines)


def _number(value: float | None) -> str:
    return "-" if value is None else f"{value:.4f}"


def _cell(stats: dict[str, Any] | None) -> str:
    if not stats or stats.get("mean") is None:
        return "-"
    return f"{stats['mean']:.4f}±{stats['std']:.4f}"
