"""The paper's UTS-ratio ablation (docs/design.md §9): run plan, training, scoring, claims, outputs.

``scripts/ablation_uts_ratio.py`` is its command line (it documents the runs); this module holds
the pieces, so tests and other experiments can plan, score and check runs without it.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from torch.utils.data import Dataset

from gp2.config import Config, from_dict, load_config, to_dict
from gp2.data import build_dataset
from gp2.data.synthetic import make_synthetic
from gp2.engine.trainer import Trainer
from gp2.evaluation import evaluate_model
from gp2.evaluation.metrics import mean_over_images
from gp2.evaluation.planarity import planarity_error
from gp2.evaluation.plot import line_plot
from gp2.evaluation.pointcloud import depth_to_points, render_points, write_ply
from gp2.evaluation.protocols import protocol_for
from gp2.evaluation.report import side_by_side, write_json, write_png
from gp2.evaluation.scoring import ScoredSample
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
    domain_ratio: float = 0.2


# Sized for the 2-core CPU: FULL ~13 runs x ~3.5 min, QUICK 5 runs x ~1.2 min (docs/results.md
# says how these were chosen and what regime they reach).
FULL = Budget((0.05, 0.1, 0.2, 0.5, 1.0), 1000, 1000, 60, (64, 64), 12, "simple", True)
QUICK = Budget((0.2, 1.0), 400, 600, 40, (64, 64), 12, "simple", False)


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One training run: its name, method, UTS ratio, loss and mixture."""

    name: str
    method: str
    ratio: float | None
    loss: str
    datasets: tuple[dict[str, Any], ...]


# --- data ----------------------------------------------------------------------------------


def prepare_synthetic(out: Path, budget: Budget) -> dict[str, Path]:
    """Render the training and test scenes once (kept between invocations).

    The UTS-ratio runs train on indoor scenes; the domain-shift runs add a UTSS set of indoor
    and outdoor scenes. Test scenes of both kinds score every run.
    """
    h, w = budget.size
    tag = f"{budget.preset}_{h}x{w}"
    both = ("indoor", "outdoor")
    n_train, n_test = budget.num_train, budget.num_test
    folders = {
        "train": (out / f"data_{tag}_indoor_n{n_train}", "train", n_train, 0, ("indoor",)),
        "test_indoor": (out / f"data_{tag}_test_indoor_n{n_test}", "test", n_test, 1, ("indoor",)),
        "test_outdoor": (
            out / f"data_{tag}_test_outdoor_n{n_test}",
            "test",
            n_test,
            2,
            ("outdoor",),
        ),
    }
    if budget.domain_shift:
        folders["train_mixed"] = (
            out / f"data_{tag}_mixed_n{budget.num_train}", "train", budget.num_train, 3, both
        )  # fmt: skip
    for folder, split, num, seed, kinds in folders.values():
        if not (folder / "data_manifests" / "synthetic" / f"{split}.txt").is_file():
            make_synthetic(
                folder, num, budget.size, seed=seed, kinds=kinds, split=split,
                preset=budget.preset,
            )  # fmt: skip
    return {key: value[0] for key, value in folders.items()}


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
        utss_mixed = entry(mixed, supervision="utss")
        runs.append(RunSpec("shift_gp2", "gp2", r, "gp2", (uts_indoor, utss_mixed)))
        runs.append(RunSpec("shift_uts_only", "uts_only", r, "uts_only", (uts_indoor,)))
    return runs


# --- training and scoring ------------------------------------------------------------------


def run_config(
    spec: RunSpec, out: Path, budget: Budget, model: str, overrides: list[str]
) -> Config:
    """The validated config of ``spec``: the base config with this run's data, loss and budget."""
    tree = to_dict(load_config(BASE_CONFIG, overrides))
    tree["data"]["train"] = [dict(d) for d in spec.datasets]
    tree["data"]["crop_size"] = list(budget.size)
    if any(d["name"] != "synthetic" for d in spec.datasets):
        # Real photos (NYU raw: 640x480) are brought to the crop's scale before cropping.
        tree["data"]["transform"]["resize_shorter"] = min(budget.size)
    tree["loss"]["name"] = spec.loss
    tree["model"]["name"] = model
    tree["train"].update(
        max_steps=budget.steps, batch_size=budget.batch_size, run_dir=str(out / spec.name)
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
    summary = {}
    for name, column in columns.items():
        pairs = [(r[column], r["num_valid"]) for r in rows if r.get(column) is not None]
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
    fit = Trainer(cfg).fit()
    if fit["interrupted"]:
        raise SystemExit(f"{spec.name} interrupted at step {fit['step']}; re-run to resume")
    result = {
        "name": spec.name,
        "method": spec.method,
        "ratio": spec.ratio,
        "steps": fit["step"],
        "samples_per_s": fit["samples_per_s"],
        "metrics": evaluate_run(run_dir, test_sets, short_side),
    }
    write_json(result_path, result)
    return result


# --- the paper's claims --------------------------------------------------------------------


def _delta(results: dict[str, dict], name: str, split: str = "all") -> float:
    value = results.get(name, {}).get("metrics", {}).get(split, {}).get("delta1_err")
    return math.nan if value is None else float(value)


def claim_checks(
    results: dict[str, dict], ratios: tuple[float, ...], split: str = "all"
) -> list[dict[str, Any]]:
    """The paper's claims as checks on test set ``split`` (thresholds fixed by the issue)."""

    def delta(name: str) -> float:
        return _delta(results, name, split)

    gp2_20, uts_100, utss = delta("gp2_r0.2"), delta("uts_only_r1"), delta("utss_only")
    below = [r for r in ratios if r < 1.0]
    wins = {r: (delta(f"gp2_r{r:g}"), delta(f"uts_only_r{r:g}")) for r in below}
    uts_curve = [delta(f"uts_only_r{r:g}") for r in ratios]
    # (claim, passed, detail, the numbers it rests on): a check missing a run is left out.
    checks = [
        (
            "GP² at 20 % UTS within 1.25x of UTS-only on 100 % UTS (delta1 error)",
            gp2_20 <= 1.25 * uts_100,
            f"{gp2_20:.4f} vs 1.25 x {uts_100:.4f} = {1.25 * uts_100:.4f}",
            [gp2_20, uts_100],
        ),
        (
            "UTSS-only has at least 5x the delta1 error of GP² at 20 % UTS",
            utss >= 5 * gp2_20,
            f"{utss:.4f} vs 5 x {gp2_20:.4f} = {5 * gp2_20:.4f}",
            [utss, gp2_20],
        ),
        (
            "GP² beats UTS-only at every UTS ratio below 1.0",
            bool(wins) and all(g < u for g, u in wins.values()),
            ", ".join(f"r={r:g}: {g:.4f} vs {u:.4f}" for r, (g, u) in wins.items()),
            [v for pair in wins.values() for v in pair],
        ),
        (
            "regime: UTS-only improves with more UTS data (first vs last ratio)",
            len(uts_curve) > 1 and uts_curve[0] > uts_curve[-1],
            " -> ".join(f"{v:.4f}" for v in uts_curve),
            uts_curve,
        ),
    ]
    return [
        {"claim": claim, "passed": passed, "detail": detail}
        for claim, passed, detail, values in checks
        if not any(math.isnan(v) for v in values)
    ]


# --- outputs -------------------------------------------------------------------------------


def write_figure(
    results: dict[str, dict], ratios: tuple[float, ...], path: Path, split: str = "all"
) -> Path:
    """delta1 error vs UTS ratio, one line per method, UTSS-only as a dashed reference."""

    def curve(method: str) -> list[float]:
        return [_delta(results, f"{method}_r{r:g}", split) for r in ratios]

    series = {
        "GP2 (all data)": (ratios, curve("gp2")),
        "UTS-only (UTS part)": (ratios, curve("uts_only")),
    }
    hlines = {"UTSS-only": _delta(results, "utss_only", split)} if "utss_only" in results else {}
    return line_plot(
        path, series, title=f"Scale-only delta1.25 error, held-out {split} scenes",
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
    test_sets: dict[str, Dataset]
    synthetic: bool


def synthetic_data(out: Path, budget: Budget) -> Data:
    """Rendered scenes (kept in ``out`` between invocations); tested on indoor and outdoor."""
    folders = prepare_synthetic(out, budget)
    mixed = None
    if budget.domain_shift:
        mixed = {"name": "synthetic", "root": str(folders["train_mixed"])}
    test_sets = {
        kind: build_dataset("synthetic", folders[f"test_{kind}"], "test")
        for kind in ("indoor", "outdoor")
    }
    return Data({"name": "synthetic", "root": str(folders["train"])}, mixed, test_sets, True)


def dataset_data(train: str, train_root: str | None, test: str, test_root: str | None) -> Data:
    """A real training set (e.g. NYU raw) and its test split."""
    test_sets = {test: build_dataset(test, test_root, "test")}
    return Data({"name": train, "root": train_root}, None, test_sets, False)


def train_all(
    runs: list[RunSpec], data: Data, out: Path, budget: Budget, model: str, **options: Any
) -> dict[str, dict]:
    """Train and score every run (printing its name); a run whose loss and mixture equal an
    earlier run's shares its result. ``options``: ``overrides``, ``rescore``."""
    results: dict[str, dict] = {}
    trained: dict[str, str] = {}  # what a run trains on (loss + mixture) -> the run that did
    for i, spec in enumerate(runs, start=1):
        print(f"[{i}/{len(runs)}] {spec.name}", flush=True)
        recipe = json.dumps([spec.loss, spec.datasets], sort_keys=True)
        if recipe in trained:  # e.g. shift_uts_only trains exactly what uts_only_r0.2 does
            same = results[trained[recipe]]
            results[spec.name] = {**same, "name": spec.name, "same_as": trained[recipe]}
            continue
        cfg = run_config(spec, out, budget, model, options.get("overrides", []))
        results[spec.name] = train_and_score(
            spec, cfg, data.test_sets, min(budget.size), rescore=options.get("rescore", False)
        )
        trained[recipe] = spec.name
    return results


def run_ablation(
    out: Path, budget: Budget, data: Data, model: str, *, pictures: int = 3, **options: Any
) -> str:
    """The whole ablation into ``out`` (results.json, uts_ratio.png, point clouds); returns
    the report :func:`format_report` prints. ``options`` as in :func:`train_all`."""
    results = train_all(
        plan_runs(budget, data.train, data.mixed), data, out, budget, model, **options
    )
    primary = "indoor" if data.synthetic else "all"
    checks = claim_checks(results, budget.ratios, primary)
    report = {
        "budget": dataclasses.asdict(budget),
        "model": model,
        "primary_test_set": primary,
        "runs": results,
        "checks": checks,
    }
    write_json(out / "results.json", report)
    write_figure(results, budget.ratios, out / "uts_ratio.png", primary)
    if data.synthetic and pictures > 0:
        pick = {"GP2 r=0.2": "gp2_r0.2", "UTSS-only": "utss_only"}
        chosen = {label: out / name for label, name in pick.items() if name in results}
        point_cloud_pictures(
            out / "pointclouds", chosen, data.test_sets["indoor"], pictures, min(budget.size)
        )
    return format_report(results, checks, primary)


def format_report(results: dict[str, dict], checks: list[dict[str, Any]], split: str) -> str:
    """The results table (every test set) and the PASS/FAIL lines."""
    shown = (*REPORTED, "structure_delta1_err")
    lines = [f"{'run':<16}{'test set':<10}" + "".join(f"{m[:14]:>15}" for m in shown)]
    for name, result in results.items():
        for set_name, metrics in result["metrics"].items():
            if set_name == "all" and len(result["metrics"]) > 2:
                continue
            cells = "".join(
                f"{v:>15.4f}" if v is not None else f"{'-':>15}"
                for v in (metrics.get(m) for m in shown)
            )
            lines.append(f"{name:<16}{set_name:<10}{cells}")
    lines.append(f"claims, on the {split} test scenes:")
    for check in checks:
        lines.append(
            f"{'PASS' if check['passed'] else 'FAIL'}: {check['claim']} ({check['detail']})"
        )
    return "\n".join(lines)
