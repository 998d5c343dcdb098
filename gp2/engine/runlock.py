"""One training process per run directory: an OS advisory lock on ``<run_dir>/.lock``.

Two runs writing one ``run_dir`` would overwrite each other's ``last.pt`` and ``config.yaml``
without either noticing. The lock is ``fcntl.flock`` on the lock file, so the kernel drops it
when its holder dies (even by ``kill -9``); the file holds the holder's PID and command line so
that the refusal can name it. A lock file whose PID is gone is stale and is taken over with a
warning.
"""

from __future__ import annotations

import fcntl
import os
import sys
import warnings
from pathlib import Path

from gp2.errors import RunLockedError

LOCK_NAME = ".lock"


class RunLock:
    """``with RunLock(run_dir):`` or ``acquire()`` / ``release()``; re-entrant in one process."""

    def __init__(self, run_dir: str | Path) -> None:
        self.path = Path(run_dir) / LOCK_NAME
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> RunLock:
        """Take the lock; ``RunLockedError`` naming the holder when a live process has it."""
        if self._fd is not None:
            return self
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(fd)
            os.close(fd)
            raise RunLockedError(
                f"run_dir {self.path.parent} is in use by {holder}; wait for it, stop it, or "
                f"use another train.run_dir"
            ) from None
        previous = _read_holder(fd)
        if previous != "nobody":
            # flock is released by the kernel on exit, so a PID left in the file is a dead run.
            warnings.warn(f"taking over the stale lock {self.path} of {previous}", stacklevel=2)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\t{' '.join(sys.argv)}\n".encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        """Empty the lock file (a clean exit leaves nothing stale) and drop the lock."""
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        try:
            os.ftruncate(fd, 0)
        finally:
            os.close(fd)  # closing drops the flock

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()

    def __del__(self) -> None:
        if getattr(self, "_fd", None) is not None:
            os.close(self._fd)


def _read_holder(fd: int) -> str:
    """``"PID 123 (command)"`` from the lock file, or ``"nobody"`` when it is empty."""
    text = os.pread(fd, 4096, 0).decode(errors="replace").strip()
    if not text:
        return "nobody"
    pid, _, command = text.partition("\t")
    alive = "" if _alive(pid) else ", no longer running"
    return f"PID {pid} ({command or '?'}{alive})"


def _alive(pid: str) -> bool:
    if not pid.isdigit():
        return False
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
