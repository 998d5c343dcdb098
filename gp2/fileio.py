"""Atomic file writes: the one home of write-to-a-temp-file-then-``os.replace``.

A reader (or a resumed job) sees either the old file or the complete new one, never a truncated
file, whatever moment the writer is killed at. The temp file sits beside the target (same file
system, so the rename is atomic) and is named ``.<name>.tmp<pid>`` so that concurrent writers never
share one and orphans left by a ``kill -9`` are recognisable (:func:`orphaned_temp_files`).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

TEMP_MARK = ".tmp"


def temp_path_for(path: Path) -> Path:
    """The temp file this process writes before replacing ``path``."""
    return path.with_name(f".{path.name}{TEMP_MARK}{os.getpid()}")


@contextmanager
def atomic_path(path: str | Path, *, fsync: bool = True) -> Iterator[Path]:
    """Yield a temp path to write; on normal exit it replaces ``path``, on error it is removed.

    ``fsync`` flushes the data to disk before the rename, so a power loss cannot leave the new
    name pointing at unwritten blocks.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path_for(path)
    try:
        yield tmp
        if fsync:
            with open(tmp, "rb") as handle:
                os.fsync(handle.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_text_atomic(path: str | Path, text: str, *, fsync: bool = True) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_path(path, fsync=fsync) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_bytes_atomic(path: str | Path, data: bytes, *, fsync: bool = True) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path, fsync=fsync) as tmp:
        tmp.write_bytes(data)


def json_safe(data: Any) -> Any:
    """``data`` with every non-finite float (NaN, inf) replaced by ``None``: a metric that does
    not apply to a dataset is ``null`` in JSON, which strict readers accept."""
    if isinstance(data, float):
        return data if math.isfinite(data) else None
    if isinstance(data, dict):
        return {key: json_safe(value) for key, value in data.items()}
    if isinstance(data, (list, tuple)):
        return [json_safe(value) for value in data]
    return data


def write_json(path: str | Path, data: Any) -> Path:
    """``data`` as indented, standard JSON (non-finite floats become ``null``), atomically."""
    path = Path(path)
    write_text_atomic(path, json.dumps(json_safe(data), indent=2, allow_nan=False) + "\n")
    return path


def load_torch_file(path: str | Path, what: str = "checkpoint", map_location: Any = "cpu") -> Any:
    """A ``torch.save`` file read with ``weights_only=True`` (tensors and plain data, never
    pickled code). A missing file is a ``FileNotFoundError``, any file torch cannot read this
    way (truncated, foreign, a pickle payload) a ``ValueError``: one line naming ``what`` and the
    path, and never the advice to turn ``weights_only`` off."""
    import torch  # on use: the config and the command lines import this module

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} {path} does not exist (or is not a file)")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # torch raises many types for truncated or foreign files
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        reason = first if "weights_only" not in first else "not a tensors-only torch file"
        raise ValueError(
            f"{what} {path} cannot be read ({reason[:200]}); is it a complete, gp2-readable "
            f"file? Re-download or re-create it, or pick another"
        ) from None


def orphaned_temp_files(folder: str | Path) -> list[Path]:
    """Temp files in ``folder`` whose writing process is gone (left by a kill mid-write)."""
    orphans = []
    for candidate in Path(folder).glob(f".*{TEMP_MARK}*"):
        pid = candidate.name.rpartition(TEMP_MARK)[2]
        if pid.isdigit() and not _alive(int(pid)):
            orphans.append(candidate)
    return sorted(orphans)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
