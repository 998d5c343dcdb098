"""Atomic checkpoints: ``last.pt``, the latest k ``step_*.pt`` and ``best.pt`` in a run directory.

A checkpoint is a plain dict of tensors and primitive containers, so it loads with
``torch.load(weights_only=True)``. It always carries ``"model_config"`` and ``"model"`` (the
unwrapped state dict), which is all ``gp2.models.load_model`` needs.
"""

from __future__ import annotations

import os
import random
import shutil
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gp2.fileio import atomic_path, load_torch_file, orphaned_temp_files

LAST = "last.pt"
BEST = "best.pt"


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> None:
    """Write ``state`` to ``path`` atomically (``gp2.fileio``): a kill never leaves half."""
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint with ``weights_only=True``; a one-line error names a bad file."""
    state = load_torch_file(path, "checkpoint", map_location)
    if not isinstance(state, dict) or "model" not in state or "model_config" not in state:
        raise ValueError(f"checkpoint {path} lacks 'model'/'model_config'; not a gp2 checkpoint")
    return state


class CheckpointManager:
    """Saves into ``run_dir``: ``last.pt`` every time, ``step_XXXXXXXX.pt`` (keep ``keep_last``)
    at periodic saves, ``best.pt`` when asked."""

    def __init__(self, run_dir: str | Path, keep_last: int = 3) -> None:
        self.run_dir = Path(run_dir)
        self.keep_last = keep_last
        self.last_written: Path | None = None

    @property
    def last(self) -> Path:
        return self.run_dir / LAST

    @property
    def best(self) -> Path:
        return self.run_dir / BEST

    def save(self, state: dict[str, Any], step: int, *, periodic: bool = False) -> Path:
        """Write ``last.pt`` (and a kept ``step_*.pt`` copy when ``periodic``); returns the
        file written. The copies are links to that file, never to whatever ``last.pt`` is by
        the time of linking."""
        written = self.last
        if periodic and self.keep_last > 0:
            written = self.run_dir / f"step_{step:08d}.pt"
            save_checkpoint(written, state)
            _link_or_copy(written, self.last)
            for old in self.step_checkpoints()[: -self.keep_last]:
                old.unlink(missing_ok=True)
        else:
            save_checkpoint(self.last, state)
        self.last_written = written
        return written

    def save_best(self) -> Path:
        """Make ``best.pt`` a copy of the checkpoint this manager wrote last."""
        _link_or_copy(self.last_written or self.last, self.best)
        return self.best

    def load_resumable(self, map_location: str | torch.device = "cpu") -> tuple[dict, Path]:
        """``last.pt``, or when it cannot be read the newest loadable ``step_*.pt`` (with a
        warning naming both); the error about ``last.pt`` when none can be read."""
        try:
            return load_checkpoint(self.last, map_location), self.last
        except ValueError as err:
            for candidate in reversed(self.step_checkpoints()):
                try:
                    state = load_checkpoint(candidate, map_location)
                except ValueError:
                    continue
                warnings.warn(
                    f"{self.last} cannot be read ({err}); resuming from {candidate} instead",
                    stacklevel=2,
                )
                return state, candidate
            raise

    def remove_orphaned_temp_files(self) -> list[Path]:
        """Delete the temp files a killed writer left in the run directory; returns them."""
        orphans = orphaned_temp_files(self.run_dir) if self.run_dir.is_dir() else []
        for orphan in orphans:
            orphan.unlink(missing_ok=True)
        return orphans

    def step_checkpoints(self) -> list[Path]:
        """The kept ``step_*.pt`` files, oldest first."""
        return sorted(self.run_dir.glob("step_*.pt"))


def _link_or_copy(src: Path, dst: Path) -> None:
    # A hard link costs nothing; a later os.replace of last.pt leaves the linked inode intact.
    with atomic_path(dst) as tmp:
        tmp.unlink(missing_ok=True)  # left by an earlier process of the same pid
        try:
            os.link(src, tmp)
        except OSError:
            shutil.copyfile(src, tmp)


def capture_rng_state() -> dict[str, Any]:
    """torch / CUDA / numpy / python RNG states as tensors and primitives (weights_only-safe)."""
    np_state = np.random.get_state(legacy=False)
    version, mt_state, gauss = random.getstate()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "key": torch.from_numpy(np_state["state"]["key"].astype(np.int64)),
            "pos": int(np_state["state"]["pos"]),
            "has_gauss": int(np_state["has_gauss"]),
            "gauss": float(np_state["gauss"]),
        },
        "python": {"version": version, "state": list(mt_state), "gauss": gauss},
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng_state(state: dict[str, Any]) -> None:
    """Inverse of :func:`capture_rng_state`."""
    torch.set_rng_state(state["torch"])
    numpy_state = state["numpy"]
    np.random.set_state(
        {
            "bit_generator": "MT19937",
            "state": {
                "key": numpy_state["key"].numpy().astype(np.uint32),
                "pos": numpy_state["pos"],
            },
            "has_gauss": numpy_state["has_gauss"],
            "gauss": numpy_state["gauss"],
        }
    )
    python = state["python"]
    random.setstate((python["version"], tuple(python["state"]), python["gauss"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
