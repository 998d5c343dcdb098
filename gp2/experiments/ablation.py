"""The paper's UTS-ratio ablation (docs/design.md §9): run plan, training, scoring, claims, outputs.

``scripts/ablation_uts_ratio.py`` is its command line (it documents the runs); this module holds
the pieces, so tests and other experiments can plan, score and check runs without it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from torch.utils.data import Dataset

from gp2.config import Config, from_dict, load_config, to_dict
from gp2.data import build_dataset
from gp2.engine.trainer import Trainer
from gp2.errors import TrainingError
from gp2.evaluation import evaluate_model
from gp2.evaluation.metrics import MIN_VALID_PIXELS, mean_over_images
from gp2.evaluation.planarity import planarity_error
from gp2.evaluation.plot import line_plot
from gp2.evaluation.pointcloud import depth_to_points, render_points, write_ply
from gp2.evaluation.protocols import protocol_for
from gp2.evaluation.report import side_by_side, write_png
from gp2.evaluation.scoring import MEDIAN_COLUMNS, ScoredSample
from gp2.experiments.parallel import spawn_pool
from gp2.fileio import write_json
from gp2.models import load_model
from gp2.structures import Alignment, Sample

BASE_CONFIG = "ablation_synthetic_uts_ratio"
# point_rel is left out: with the true intrinsics it equals rel exactly.
REPORTED = ("delta1_err", "rel", "point_rmse", "planarity", "normal_err_deg")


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


def planarity_hook(scored: ScoredSample) -> dict[str, float | None]:
    """Row hook: planarity and normal error of the scale-aligned prediction's true planes
    (``scale_planarity``, ``scale_normal_err_deg``); None where the sample has no plane ids."""
    sample = scored.sample
    if "plane_id" not in sample:
        return {"scale_planarity": None, "scale_normal_err_deg": None}
    planes = planarity_error(
        scored.aligned[Alignment.SCALE][0, 0],
        sample["intrinsics"],
        sample["plane_id"][0],
        scored.valid[0, 0],
        sample.get("normals"),
    )
    return {f"scale_{key}": value for key, value in planes.items()}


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
            row_hooks=[planarity_hook],
        )
        rows_by_set[set_name] = result["rows"]
    rows_by_set["all"] = [row for rows in rows_by_set.values() for row in rows]
    return {name: summarize_rows(rows) for name, rows in rows_by_set.items()}


def summarize_rows(rows: list[dict[str, Any]]) -> dict[str, float | None]:
    """Mean of each reported metric over the scored images: the scale-only ones, and
    ``structure_delta1_err`` (delta1 after scale and shift in disparity), whose gap to
    ``delta1_err`` is what the unknown disparity shift costs."""
    columns = {metric: f"{Alignment.SCALE.value}_{metric}" for metric in REPORTED}
    columns["structure_delta1_err"] = f"{Alignment.SCALE_SHIFT.value}_delta1_err"
    columns["shift_cost"] = "shift_cost"
    columns["right_angle_err_deg"] = "scale_right_angle_err_deg"
    summary = {}
    for name, column in columns.items():
        pairs = [(r[column], r["num_valid"]) for r in rows if r.get(column) is not None]
        if column in MEDIAN_COLUMNS:
            scored = [v for v, n in pairs if n > MIN_VALID_PIXELS]
            summary[name] = float(np.median(scored)) if scored else None
        else:
            summary[name] = mean_over_images([v for v, _ in pairs], [n for _, n in pairs])
    summary["num_samples"] = len(rows)
    return summary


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
        if rescore:
            result["metrics"] = evaluate_run(run_dir, test_sets, short_side)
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


def _stat(results: dict[str, dict], name: str, split: str, metric: str = "delta1_err"):
    """``(mean, standard error of the mean)`` of ``metric`` over a cell's seeds (NaN if absent)."""
    stats = results.get(name, {}).get("metrics", {}).get(split, {}).get(metric) or {}
    if stats.get("mean") is None:
        return math.nan, math.nan
    return float(stats["mean"]), float(stats["std"]) / math.sqrt(max(1, stats["n"]))


def _beyond_noise(better: tuple[float, float], worse: tuple[float, float]) -> bool:
    """``better`` is lower than ``worse`` by more than 2 standard errors of the difference."""
    return worse[0] - better[0] > 2 * math.hypot(better[1], worse[1])


def _pm(value: tuple[float, float]) -> str:
    return f"{value[0]:.4f}±{value[1]:.4f}"


def claim_checks(
    results: dict[str, dict], ratios: tuple[float, ...], split: str = "all"
) -> list[dict[str, Any]]:
    """The paper's claims as checks on the seed means of test set ``split`` (thresholds fixed
    by the issue); a "beats" or "improves" counts only beyond 2 standard errors."""

    def stat(name: str, metric: str = "delta1_err") -> tuple[float, float]:
        return _stat(results, name, split, metric)

    gp2_20, uts_100, delta_utss = stat("gp2_r0.2"), stat("uts_only_r1"), stat("utss_only")
    shift_gp2 = stat("gp2_r0.2", "shift_cost")
    shift_utss = stat("utss_only", "shift_cost")
    wins = {r: (stat(f"gp2_r{r:g}"), stat(f"uts_only_r{r:g}")) for r in ratios if r < 1.0}
    uts_curve = [stat(f"uts_only_r{r:g}") for r in ratios]
    # (claim, passed, detail, the numbers it rests on): a check missing a run is left out.
    checks = [
        (
            "GP² at 20 % UTS within 1.25x of UTS-only on 100 % UTS (delta1 error)",
            gp2_20[0] <= 1.25 * uts_100[0],
            f"{_pm(gp2_20)} vs 1.25 x {_pm(uts_100)} = {1.25 * uts_100[0]:.4f}",
            [gp2_20[0], uts_100[0]],
        ),
        (
            "UTSS-only has at least 5x the shift cost of GP² at 20 % UTS",
            shift_utss[0] >= 5 * shift_gp2[0],
            f"{_pm(shift_utss)} vs 5 x {_pm(shift_gp2)} = {5 * shift_gp2[0]:.4f}; "
            f"delta1 ratio {delta_utss[0] / gp2_20[0]:.2f}x",
            [shift_utss[0], shift_gp2[0], delta_utss[0]],
        ),
        (
            "GP² beats UTS-only at every UTS ratio below 1.0 (beyond 2 SE)",
            bool(wins) and all(_beyond_noise(g, u) for g, u in wins.values()),
            ", ".join(f"r={r:g}: {_pm(g)} vs {_pm(u)}" for r, (g, u) in wins.items()),
            [v[0] for pair in wins.values() for v in pair],
        ),
        (
            "regime: UTS-only improves with more UTS data (first vs last ratio, beyond 2 SE)",
            len(uts_curve) > 1 and _beyond_noise(uts_curve[-1], uts_curve[0]),
            " -> ".join(_pm(v) for v in uts_curve),
            [v[0] for v in uts_curve],
        ),
    ]
    return [
        {"claim": claim, "split": split, "passed": passed, "detail": detail}
        for claim, passed, detail, values in checks
        if not any(math.isnan(v) for v in values)
    ]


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

    @property
    def test_sets(self) -> dict[str, Dataset]:
        return {name: build_eval_set(entry) for name, entry in self.test_specs.items()}


def synthetic_data(budget: Budget) -> Data:
    """Procedural scenes with disjoint seeds: indoor training scenes, an indoor + outdoor UTSS
    set for the domain shift, and indoor and outdoor test scenes."""
    n_train, n_test = budget.num_train, budget.num_test
    train = synthetic_entry(budget, "train", n_train, 0, ("indoor",))
    mixed = synthetic_entry(budget, "train", n_train, 3, ("indoor", "outdoor"))
    tests = {
        kind: synthetic_entry(budget, "test", n_test, 1 + i, (kind,))
        for i, kind in enumerate(("indoor", "outdoor"))
    }
    return Data(train, mixed if budget.domain_shift else None, tests, True)


def dataset_data(train: str, train_root: str | None, test: str, test_root: str | None) -> Data:
    """A real training set (e.g. NYU raw) and its test split."""
    tests = {test: {"name": test, "split": "test", "root": test_root, "options": {}}}
    return Data({"name": train, "root": train_root}, None, tests, False)


def run_ablation(
    out: Path, budget: Budget, data: Data, model: str, *, pictures: int = 3, **options: Any
) -> str:
    """The whole ablation into ``out`` (results.json, uts_ratio.png, point clouds); returns
    the report :func:`format_report` prints. ``options`` as in :func:`train_all`."""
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
        "cells": results,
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
    return format_report(results, checks, primary)


def format_report(results: dict[str, dict], checks: list[dict[str, Any]], split: str) -> str:
    """The results table (mean ± std over seeds, every test set) and the PASS/FAIL lines."""
    shown = (*REPORTED, "structure_delta1_err", "shift_cost", "right_angle_err_deg")
    lines = [f"{'run':<16}{'test set':<10}" + "".join(f"{m[:18]:>19}" for m in shown)]
    for name, result in results.items():
        for set_name, metrics in result["metrics"].items():
            if set_name == "all" and len(result["metrics"]) > 2:
                continue
            cells = "".join(f"{_cell(metrics.get(m)):>19}" for m in shown)
            lines.append(f"{name:<16}{set_name:<10}{cells}")
    seeds = sorted({n for r in results.values() for n in [len(r.get("seeds", []))]})
    lines.append(f"mean ± std over {'/'.join(map(str, seeds))} seeds; claims on the seed means:")
    for check in checks:
        status = "PASS" if check["passed"] else "FAIL"
        lines.append(f"{status} [{check['split']}]: {check['claim']} ({check['detail']})")
    return "\n".join(lines)


def _cell(stats: dict[str, Any] | None) -> str:
    if not stats or stats.get("mean") is None:
        return "-"
    return f"{stats['mean']:.4f}±{stats['std']:.4f}"
