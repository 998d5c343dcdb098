"""The PCM's evaluation report, ``scripts/eval_pcm.py``'s logic (docs/design.md §5, §9).

Every run (a label and a ``task.name=pcm`` checkpoint) is scored on the same held-out scenes:
the sealed test split ``pcm_scenes`` of ``docs/results/sealed_splits.json`` for the reported
figures, or split ``val`` to choose between designs. The primary baseline uses no information
from the image: the constant focal (and shift) fitted on the headline run's training scenes
(:func:`gp2.evaluation.pcm_eval.fit_constant_baseline`); the chain's 60° start is the second.
The headline is named before scoring (``--headline``, and for the sealed split in the sealed
file), never picked by its score. Comparisons are paired over the same scenes (t, df, p).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from gp2.bench.machine import loadavg, machine
from gp2.config import from_dict
from gp2.data import build_dataset
from gp2.errors import ConfigError
from gp2.evaluation.pcm_eval import (
    PCM_EVAL_SEED,
    ConstantBaseline,
    evaluate_pcm_on_dataset,
    fit_constant_baseline,
)
from gp2.evaluation.statistics import paired_difference
from gp2.experiments.sealed import DEVELOPMENT_SPLIT, SEALED_SPLIT, provenance, split_spec, utc_now
from gp2.fileio import load_torch_file
from gp2.models.pcm import load_pcm

CLAIM = "pcm"  # its record in docs/results/sealed_splits.json
SEALED_NAME = "pcm_scenes"
# Perturbations of the training scenes the constant shift is fitted on (scene i: seed + i),
# apart from the held-out scenes' PCM_EVAL_SEED.
PCM_FIT_SEED = 2_000_003
# The task options that shape the perturbations (pcm_training_pair's ranges).
RANGES = ("shift_range", "scale_range")
# The target: the PCM's focal error at most half the best constant's.
TARGET_RATIO = 2.0
# The LeReS paper reports its focal accuracy as a figure; see docs/results.md "PCM".
LERES_PUBLISHED = {
    "source": "Yin et al., Learning to Recover 3D Scene Shape from a Single Image, CVPR 2021 "
    "(LeReS), its focal-length comparison figure",
    "what": "recovered focal on real images (2D-3D-S), compared with Hold-Geoffroy et al.'s "
    "single-image calibration, as a curve over an error threshold",
    "value": None,
    "note": "the paper's full text could not be retrieved offline here, so no number is quoted; "
    "it is reported as a curve, not as the mean relative error this table uses",
}


def held_out_scenes(split: str, num: int, size: tuple[int, int], seed: int) -> tuple[Any, dict]:
    """The scored scenes and their record: the sealed split whole (``num``/``size`` must be
    its own), or ``val`` scenes from ``seed``."""
    if split == SEALED_SPLIT:
        spec = split_spec(SEALED_NAME)
        if (num, list(size)) != (spec["num"], spec["size"]):
            raise ConfigError(
                f"the sealed split {SEALED_NAME} is {spec['num']} scenes at {spec['size']}; "
                f"got --num {num} --size {list(size)}: score other sets on --split val"
            )
        options = {k: spec[k] for k in ("num", "size", "seed", "kinds", "preset")}
    elif split == DEVELOPMENT_SPLIT:
        options = {"num": num, "size": list(size), "seed": seed}
    else:
        raise ConfigError(f"--split must be {SEALED_SPLIT} or {DEVELOPMENT_SPLIT}, got {split!r}")
    dataset = build_dataset("synthetic", None, split, geometry=False, **options)
    return dataset, {"dataset": "synthetic", "split": split, **options}


def run_record(path: str | Path) -> dict[str, Any]:
    """What a PCM checkpoint says about its training: steps, settings, wall time (seconds from
    the run's ``config.yaml`` to the checkpoint)."""
    path = Path(path)
    state = load_torch_file(path, "PCM checkpoint")
    state = state if isinstance(state, dict) else {}
    config = state.get("config", {})
    # The trainer's own wall time when its results file is there; else from file times.
    results, config_file = path.parent / "results.json", path.parent / "config.yaml"
    if results.is_file():
        wall, note = json.loads(results.read_text()).get("seconds"), "the trainer's wall time"
    elif config_file.is_file():
        wall = path.stat().st_mtime - config_file.stat().st_mtime
        note = "config.yaml written (start) to the checkpoint written (end)"
    else:
        wall, note = None, None
    return {
        "checkpoint": str(path),
        "steps": state.get("trainer", {}).get("step"),
        "model": state.get("model_config"),
        "task": config.get("task"),
        "loss": config.get("loss"),
        "train_scenes": [spec.get("options") for spec in config.get("data", {}).get("train", [])],
        "batch_size": config.get("train", {}).get("batch_size"),
        "optim": config.get("optim"),
        "train_wall_s": None if wall is None else round(wall, 1),
        "train_wall_note": note,
    }


def training_constant(path: Path, max_samples: int | None = None) -> tuple[ConstantBaseline, dict]:
    """The constant baseline fitted on the training scenes of checkpoint ``path`` (its first
    training set, as its recorded config names it), with the record of what it was fitted on."""
    state = load_torch_file(path, "PCM checkpoint")
    if not isinstance(state, dict) or "config" not in state:
        raise ConfigError(
            f"{path}: holds no training config, so the best-constant baseline has no training "
            f"scenes to be fitted on; pass the run's own checkpoint (run_dir/last.pt) as --headline"
        )
    config = from_dict(state["config"])
    spec = config.data.train[0]
    dataset = build_dataset(spec.name, config.data.roots.get(spec.name), "train", **spec.options)
    ranges = {key: tuple(config.task.options[key]) for key in RANGES if key in config.task.options}
    fitted = fit_constant_baseline(dataset, seed=PCM_FIT_SEED, max_samples=max_samples, **ranges)
    record = {
        "focal_over_height": fitted.focal_over_height,
        "shift": fitted.shift,
        "fitted_on": {
            "dataset": spec.name,
            "split": "train",
            "options": spec.options,
            "num": len(dataset) if max_samples is None else max_samples,
            "perturbation_seed": f"{PCM_FIT_SEED} + scene index",
        },  # fmt: skip
    }
    return fitted, record


def by_metric(summary: dict[str, dict[str, float]]) -> dict[str, dict[str, float]]:
    """``{metric: {row: value}}`` from a ``{row: {metric: value}}`` summary."""
    out: dict[str, dict[str, float]] = {}
    for section, values in summary.items():
        for metric, value in values.items():
            out.setdefault(metric, {})[section] = value
    return out


def target_checks(result: dict[str, Any]) -> list[dict[str, Any]]:
    """The targets, each with ``passed``: the PCM's focal error at most half the best constant's
    (and, second, the 60° guess's), and its point RMSE nearer the true intrinsics' than the best
    constant's."""
    focal, rmse = result["focal_rel_err"], result["point_rmse"]
    checks = []
    for row, name in (("best_constant_focal", "best constant focal"), ("fixed_60deg", "60°")):
        ratio = focal[row] / focal["pcm"]
        checks.append({
            "check": f"focal error, {name} / PCM = {ratio:.2f}x (target >= {TARGET_RATIO:g}x)",
            "passed": ratio >= TARGET_RATIO, "ratio": ratio, "baseline": row,
        })  # fmt: skip
    to_true = abs(rmse["pcm"] - rmse["true_intrinsics"])
    to_constant = abs(rmse["pcm"] - rmse["best_constant_focal"])
    checks.append({
        "check": f"point RMSE with the recovered focal is {to_true:.3f} from the true "
        f"intrinsics' and {to_constant:.3f} from the best constant's (target: nearer the true)",
        "passed": to_true < to_constant,
    })  # fmt: skip
    return checks


def pcm_report(
    runs: dict[str, Path],
    headline: str,
    split: str,
    scenes: tuple[Any, dict],
    compare: list[tuple[str, str]],
    batch_size: int = 16,
    fit_samples: int | None = None,
    scored_before: list[str] = (),
) -> dict[str, Any]:
    """Score every run on ``scenes`` (:func:`held_out_scenes`) beside the constant baseline of
    the headline's training scenes; the JSON ``eval_pcm.py`` writes."""
    start = time.perf_counter()
    dataset, scene_record = scenes
    constant, constant_record = training_constant(runs[headline], fit_samples)
    scored, records, scored_utc = {}, {}, utc_now()
    for label, path in runs.items():
        began = time.perf_counter()
        scored[label] = evaluate_pcm_on_dataset(
            load_pcm(path), dataset, seed=PCM_EVAL_SEED, batch_size=batch_size, progress=True,
            constant=constant,
        )  # fmt: skip
        records[label] = {**run_record(path), "eval_s": round(time.perf_counter() - began, 1)}
    result = scored[headline]
    per_scene = {label: s["per_scene"] for label, s in scored.items()}
    pairs = [(headline, "pcm", headline, "best_constant_focal")]
    pairs += [(a, "pcm", b, "pcm") for a, b in compare]
    out = {
        "scenes": {
            **scene_record,
            "num": result["num_scenes"],
            "perturbation_seed": f"{PCM_EVAL_SEED} + scene index",
            "batch_size": batch_size,
        },  # fmt: skip
        "headline_run": headline,
        "constant_baseline": constant_record,
        **by_metric(result["mean"]),
        "std": by_metric(result["std"]),
        "runs": {
            label: {**records[label], "mean": s["mean"], "std": s["std"]}
            for label, s in scored.items()
        },  # fmt: skip
        "comparisons": [
            {
                "compared": [f"{a}:{ra}", f"{b}:{rb}"],
                "focal_rel_err_diff": paired_difference(
                    per_scene[a][ra]["focal_rel_err"], per_scene[b][rb]["focal_rel_err"]
                ),
            }
            for a, ra, b, rb in pairs
        ],  # fmt: skip
        "published": {"leres": LERES_PUBLISHED},
    }
    out["checks"] = target_checks(out)
    if split == SEALED_SPLIT:
        out["sealed"] = provenance(CLAIM, [*scored_before, scored_utc])
    out.update(machine=machine(), loadavg_at_end=loadavg(), date=utc_now(),
               wall_time_s=round(time.perf_counter() - start, 1))  # fmt: skip
    return out


def report_lines(out: dict[str, Any]) -> list[str]:
    """What ``eval_pcm.py`` prints: each run's means, the paired comparisons, the checks."""
    lines = []
    for label, run in out["runs"].items():
        mean = run["mean"]["pcm"]
        lines.append(f"{label}: focal rel err {mean['focal_rel_err']:.4f}, "
                     f"shift err {mean['shift_err']:.4f}")  # fmt: skip
    constant = out["runs"][out["headline_run"]]["mean"]["best_constant_focal"]
    lines.append(f"best constant focal (training scenes): focal rel err "
                 f"{constant['focal_rel_err']:.4f}")  # fmt: skip
    for comparison in out["comparisons"]:
        d = comparison["focal_rel_err_diff"]
        a, b = comparison["compared"]
        lines.append(f"focal error {a} - {b} = {d['mean']:+.4f} (paired t = {d['t']:.2f}, "
                     f"df = {d['df']}, p = {d['p']:.2g}, n = {d['n']})")  # fmt: skip
    lines += [f"{'PASS' if c['passed'] else 'FAIL'}: {c['check']}" for c in out["checks"]]
    return lines
