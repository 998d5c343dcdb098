"""Atomic file writes: the one home of write-to-a-temp-file-then-``os.replace``.

A reader (or a resumed job) sees either the old file or the complete new one, never a truncated
file, whatever moment the writer is killed at. The temp file sits beside the target (same file
system, so the rename is atomic) and is named ``.<name>.tmp<pid>`` so that concurrent writers never
share one and orphans left by a ``kill -9`` are recognisable (:func:`orphaned_temp_files`).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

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
