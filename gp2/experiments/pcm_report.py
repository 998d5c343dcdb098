"""The PCM results file ``docs/results/pcm.json`` (``scripts/eval_pcm.py``): each scored run's
training record, the headline run's means in the issue's ``{metric: {row: value}}`` schema, the
paired comparisons, the scenes and the machine (docs/design.md §5, §7)."""

from __future__ import annotations

import datetime
import os
import platform
from pathlib import Path
from typing import Any

import torch

from gp2.evaluation.pcm_eval import PCM_EVAL_SEED, paired_difference
from gp2.fileio import load_torch_file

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


def run_record(path: str | Path) -> dict[str, Any]:
    """What a PCM checkpoint says about its training: steps, settings, wall time (seconds from
    the run's ``config.yaml`` to the checkpoint)."""
    path = Path(path)
    state = load_torch_file(path, "PCM checkpoint")
    state = state if isinstance(state, dict) else {}
    config = state.get("config", {})
    config_file = path.parent / "config.yaml"
    wall = path.stat().st_mtime - config_file.stat().st_mtime if config_file.is_file() else None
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
        "train_wall_note": "config.yaml written (start) to the checkpoint written (end)",
    }


def headline(summary: dict[str, dict[str, float]]) -> dict[str, dict[str, float]]:
    """The issue's schema: ``{metric: {row: value}}`` from a ``{row: {metric: value}}`` summary."""
    out: dict[str, dict[str, float]] = {}
    for section, values in summary.items():
        for metric, value in values.items():
            out.setdefault(metric, {})[section] = value
    return out


def machine_record() -> dict[str, Any]:
    """Platform, CPU, core count, torch version and the load average now."""
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or "unknown CPU",
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
        "loadavg_at_end": [round(v, 2) for v in os.getloadavg()],
    }


def pcm_report(
    scored: dict[str, dict[str, Any]],
    records: dict[str, dict[str, Any]],
    best: str,
    scenes: dict[str, Any],
    compare: list[tuple[str, str]],
    command: str,
) -> dict[str, Any]:
    """The results file: ``scored`` (label -> ``evaluate_pcm_on_dataset`` result) and
    ``records`` (label -> :func:`run_record` + eval time) of every run, ``best`` the headline
    run (named before scoring), ``scenes`` how the held-out scenes were made (``dataset``,
    ``split``, ``size``, ``scene_seed``, ``batch_size``), ``compare`` the
    pairs of labels whose focal errors are compared scene by scene."""
    result = scored[best]
    return {
        "command": command,
        "date": datetime.date.today().isoformat(),
        "machine": machine_record(),
        "scenes": {
            "dataset": scenes["dataset"],
            "split": scenes["split"],
            "num": result["num_scenes"],
            "size": scenes["size"],
            "scene_seed": scenes["scene_seed"],
            "perturbation_seed": f"{PCM_EVAL_SEED} + scene index",
            "batch_size": scenes["batch_size"],
        },
        "headline_run": best,
        **headline(result["mean"]),
        "std": headline(result["std"]),
        "runs": {
            label: {**records[label], "mean": s["mean"], "std": s["std"]}
            for label, s in scored.items()
        },  # fmt: skip
        "published": {"leres": LERES_PUBLISHED},
        "comparisons": [
            {
                "compared": [a, b],
                "focal_rel_err_diff": paired_difference(
                    scored[a]["per_scene"]["pcm"]["focal_rel_err"],
                    scored[b]["per_scene"]["pcm"]["focal_rel_err"],
                ),
            }
            for a, b in compare
        ],
    }
