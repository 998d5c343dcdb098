"""What a resume may change, and what it may not (docs/design.md §7).

A checkpoint records the config it was trained with and the mixture it drew from (seed and
dataset sizes). Resuming with anything else is a change: refused by default, each changed key
named, and applied with ``train.resume_changes=allow`` (the optimizer takes the new settings, the
data stream goes on from the recorded position with the new seed or sizes). What a resume cannot
apply (another network, another number of processes) is named as such, whatever the setting.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

from gp2.config import from_dict, to_dict
from gp2.errors import ConfigError, capped

# Config keys a resume may change without train.resume_changes=allow: logging and settings no
# step reads. Dotted prefixes. The run length is not among them: the schedule is built from it,
# so extending a run is an explicit train.resume_changes=allow.
RESUMABLE_CHANGES = (
    "train.run_dir",
    "train.resume",
    "train.resume_changes",
    "train.log_every",
    "train.image_every",
    "train.save_every",
    "train.keep_last",
    "train.progress",
    "train.stop_check_every",
    "eval.every",
)
# What a checkpoint must hold to continue a training (a weights file holds the first two).
TRAINING_STATE = (
    "model_config", "model", "optimizer", "scheduler", "scaler", "trainer", "loader", "rng",
    "world_size",
)  # fmt: skip
# Changed keys that the same optimizer state cannot take: it is rebuilt fresh.
FRESH_OPTIMIZER_KEYS = ("optim.name",)
MAX_LISTED = 12  # changed keys a message lists before "and N more"


def check_training_state(state: dict[str, Any], path: str | Path) -> None:
    """``ConfigError`` naming what ``state`` lacks to continue a training (a weights file)."""
    missing = [key for key in TRAINING_STATE if key not in state]
    if missing:
        raise ConfigError(
            f"{path} holds no {', '.join(missing)}: it is a weights file, not a training "
            f"checkpoint, so there is nothing to resume; resume from a last.pt or step_*.pt "
            f"written by scripts/train.py, or set train.resume=archive (or a new train.run_dir)"
        )


def config_changes(recorded: dict[str, Any], current: dict[str, Any]) -> dict[str, tuple]:
    """``{dotted key: (recorded, current)}`` of what differs, but for ``RESUMABLE_CHANGES``."""
    with contextlib.suppress(ConfigError, TypeError):  # defaults of keys added since
        recorded = to_dict(from_dict(recorded))
    old, new = _flatten(recorded), _flatten(current)
    changed = {}
    for key in sorted(set(old) | set(new)):
        if any(key == p or key.startswith(p + ".") for p in RESUMABLE_CHANGES):
            continue
        if old.get(key) != new.get(key):
            changed[key] = (old.get(key), new.get(key))
    return changed


def stream_changes(
    recorded: dict[str, Any], current: dict[str, Any], names: list[str]
) -> dict[str, tuple]:
    """How the mixture's stream differs from the recorded one: the number of samples of each
    dataset (``names``, in ``data.train`` order) and the stream's seed, as changed keys."""
    changed: dict[str, tuple] = {}
    old_sizes, new_sizes = list(recorded["sizes"]), list(current["sizes"])
    for i in range(max(len(old_sizes), len(new_sizes))):
        old = old_sizes[i] if i < len(old_sizes) else None
        new = new_sizes[i] if i < len(new_sizes) else None
        if old != new:
            name = names[i] if i < len(names) else "gone"
            changed[f"data.train.{i} ({name}) number of samples"] = (old, new)
    if recorded["seed"] != current["seed"]:
        changed["train.seed (the mixture stream)"] = (recorded["seed"], current["seed"])
    return changed


def format_changes(changed: dict[str, tuple]) -> str:
    """``key: old -> new; ...`` with each value capped (a message never quotes unbounded data)."""
    items = [f"{key}: {capped(old)} -> {capped(new)}" for key, (old, new) in changed.items()]
    more = len(items) - MAX_LISTED
    return "; ".join(items[:MAX_LISTED]) + (f"; and {more} more" if more > 0 else "")


def model_differences(recorded: dict[str, Any], current: dict[str, Any]) -> list[str]:
    """The ``model.*`` keys (``build_model`` arguments) on which two model configs differ."""
    keys = sorted(set(recorded) | set(current))
    return [f"model.{key}" for key in keys if recorded.get(key) != current.get(key)]


def used_run_dir_message(run_dir: Path, files: list[Path]) -> str:
    """Why ``train.resume=never`` refuses a ``run_dir`` that holds a run, and the ways out."""
    names = [f.name for f in files[:3]] + ([f"{len(files) - 3} more"] if len(files) > 3 else [])
    return (
        f"train.run_dir {run_dir} already holds a run ({', '.join(names)}); "
        f"train.resume=never would mix two runs' checkpoints and logs in it: use "
        f"train.resume=archive to move them into {run_dir}/archive/<time>/ first, "
        f"train.resume=auto to continue that run, or a new train.run_dir"
    )


def _flatten(tree: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(tree, dict):
        items = tree.items()
    elif isinstance(tree, (list, tuple)) and tree and isinstance(tree[0], dict):
        items = ((str(i), v) for i, v in enumerate(tree))
    else:
        return {prefix: list(tree) if isinstance(tree, tuple) else tree}
    out: dict[str, Any] = {}
    for key, value in items:
        out.update(_flatten(value, f"{prefix}.{key}" if prefix else str(key)))
    return out
