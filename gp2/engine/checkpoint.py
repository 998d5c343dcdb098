"""Atomic checkpoints: ``last.pt``, the latest k ``step_*.pt`` and ``best.pt`` in a run directory.

A checkpoint is a plain dict of tensors and primitive containers, so it loads with
``torch.load(weights_only=True)``. It always carries ``"model_config"`` and ``"model"`` (the
unwrapped state dict), which is all ``gp2.models.load_model`` needs.

A run directory holds one run's history: each checkpoint records the ``run_id`` of the run that
wrote it (``run.json`` names the directory's run), and retention and the fallback from an
unreadable ``last.pt`` only ever consider that run's files. ``last.pt``, ``step_*.pt`` and
``best.pt`` are separate files (copies, never links), so damage to one leaves the others whole.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import secrets
import shutil
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gp2.fileio import atomic_path, load_torch_file, orphaned_temp_files, write_json

LAST = "last.pt"
BEST = "best.pt"
RUN_FILE = "run.json"
ARCHIVE = "archive"
# What a training writes into its run directory (globs); ``archive`` moves exactly these.
RUN_FILES = (
    LAST, BEST, "step_*.pt", RUN_FILE, "config.yaml", "results.json", "skipped.tsv",
    "events.out.tfevents.*",
)  # fmt: skip


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> None:
    """Write ``state`` to ``path`` atomically (``gp2.fileio``): a kill never leaves half. A
    failed write (a full disk, a read-only or too small file system) is an ``OSError`` naming
    ``path`` with the system's reason; the previous file at ``path`` is left as it was."""
    path = Path(path)
    try:
        with atomic_path(path) as tmp, open(tmp, "wb") as handle:
            # Through a Python file, so a failed write keeps its errno (torch's own writer
            # reports only "unexpected pos").
            torch.save(state, handle)
    except OSError as err:
        raise _write_error(err, path) from None
    except RuntimeError as err:
        if isinstance(err.__context__, OSError):
            raise _write_error(err.__context__, path) from None
        raise


def _write_error(err: OSError, path: Path) -> OSError:
    """``err`` about the checkpoint ``path`` rather than its temp file, errno kept."""
    reason = f"{err.strerror or err} (writing a checkpoint; the previous {path.name} is intact)"
    if err.errno is None:
        return OSError(f"{path}: {reason}")
    return OSError(err.errno, reason, str(path))


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint with ``weights_only=True``; a one-line error names a bad file."""
    state = load_torch_file(path, "checkpoint", map_location)
    if not isinstance(state, dict) or "model" not in state or "model_config" not in state:
        raise ValueError(f"checkpoint {path} lacks 'model'/'model_config'; not a gp2 checkpoint")
    return state


def new_run_id() -> str:
    """A fresh run's id: 12 random hex digits."""
    return secrets.token_hex(6)


def read_run_id(run_dir: str | Path) -> str | None:
    """The run id ``run_dir/run.json`` records (None without one: a directory of older code)."""
    path = Path(run_dir) / RUN_FILE
    if not path.is_file():
        return None
    with contextlib.suppress(ValueError, OSError):
        run_id = json.loads(path.read_text(encoding="utf-8")).get("run_id")
        return run_id if isinstance(run_id, str) else None
    return None


def write_run_id(run_dir: str | Path, run_id: str | None) -> None:
    """Record ``run_id`` as the run of ``run_dir`` (``run.json``, atomically)."""
    write_json(Path(run_dir) / RUN_FILE, {"run_id": run_id})


def run_files(run_dir: str | Path) -> list[Path]:
    """The files of a training run in ``run_dir`` (:data:`RUN_FILES`), sorted; sub-folders,
    such as the demo's baselines or ``archive/``, are not among them."""
    folder = Path(run_dir)
    if not folder.is_dir():
        return []
    found = {p for pattern in RUN_FILES for p in folder.glob(pattern) if p.is_file()}
    return sorted(found)


def archive_run(run_dir: str | Path) -> Path | None:
    """Move the run files of ``run_dir`` into ``run_dir/archive/<local time>/``; returns that
    folder (None when there was nothing to move)."""
    files = run_files(run_dir)
    if not files:
        return None
    stamp = time.strftime("%Y%m%d-%H%M%S")
    target = Path(run_dir) / ARCHIVE / stamp
    suffix = 1
    while target.exists():  # two archives within one second
        target = Path(run_dir) / ARCHIVE / f"{stamp}-{suffix}"
        suffix += 1
    target.mkdir(parents=True)
    for file in files:
        os.replace(file, target / file.name)
    return target


def checkpoint_run_id(path: Path) -> str | None:
    """The ``run_id`` a checkpoint file records, read without loading its tensors (None for a
    checkpoint of older code); ``ValueError`` when the file cannot be read."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except Exception as err:  # noqa: BLE001 (torch raises many types for a bad file)
        raise ValueError(f"checkpoint {path} cannot be read ({type(err).__name__})") from None
    return state.get("run_id") if isinstance(state, dict) else None


class CheckpointManager:
    """Saves into ``run_dir``: ``last.pt`` every time, ``step_XXXXXXXX.pt`` (keep ``keep_last``)
    at periodic saves, ``best.pt`` when asked. ``run_id`` is the run the saves belong to:
    retention and :meth:`load_resumable` leave files of any other run alone."""

    def __init__(self, run_dir: str | Path, keep_last: int = 3, run_id: str | None = None) -> None:
        self.run_dir = Path(run_dir)
        self.keep_last = keep_last
        self.run_id = run_id
        self.last_written: Path | None = None
        self._owners: dict[Path, tuple[tuple[int, int], str | None]] = {}

    @property
    def last(self) -> Path:
        return self.run_dir / LAST

    @property
    def best(self) -> Path:
        return self.run_dir / BEST

    def save(self, state: dict[str, Any], step: int, *, periodic: bool = False) -> Path:
        """Write ``last.pt`` (and, when ``periodic``, first a kept ``step_*.pt`` of which
        ``last.pt`` is a copy); returns the file written. Only this run's older step files are
        pruned to ``keep_last``."""
        written = self.last
        if periodic and self.keep_last > 0:
            written = self.run_dir / f"step_{step:08d}.pt"
            save_checkpoint(written, state)
            self._owners[written] = (_signature(written), self.run_id)
            _copy(written, self.last)
            for old in self.step_checkpoints()[: -self.keep_last]:
                old.unlink(missing_ok=True)
        else:
            save_checkpoint(self.last, state)
        self.last_written = written
        return written

    def save_best(self) -> Path:
        """Make ``best.pt`` a copy of the checkpoint this manager wrote last."""
        _copy(self.last_written or self.last, self.best)
        return self.best

    def load_resumable(self, map_location: str | torch.device = "cpu") -> tuple[dict, Path]:
        """``last.pt``, or when it is missing or cannot be read the newest loadable
        ``step_*.pt`` of this run (with a warning naming both); the error about ``last.pt``
        when there is none."""
        try:
            return load_checkpoint(self.last, map_location), self.last
        except (ValueError, FileNotFoundError) as err:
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
        """This run's kept ``step_*.pt`` files, oldest first (files of another run, and files
        that cannot be read, are not listed)."""
        return [p for p in sorted(self.run_dir.glob("step_*.pt")) if self._owner(p) == self.run_id]

    def _owner(self, path: Path) -> str | None | bool:
        """The run id ``path`` records (cached by size and mtime); False when unreadable."""
        with contextlib.suppress(OSError):
            signature = _signature(path)
            cached = self._owners.get(path)
            if cached is not None and cached[0] == signature:
                return cached[1]
            with contextlib.suppress(ValueError):
                owner = checkpoint_run_id(path)
                self._owners[path] = (signature, owner)
                return owner
        return False


def _signature(path: Path) -> tuple[int, int]:
    stat = path.stat()
    return stat.st_size, stat.st_mtime_ns


def _copy(src: Path, dst: Path) -> None:
    # A copy, not a hard link: damage to one name (a write in place) must not reach the other.
    with atomic_path(dst) as tmp:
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
