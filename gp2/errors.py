"""The error classes of gp2, on the ground floor: every module may raise them, and ``gp2.cli``
maps them to one-line messages and exit codes without importing the modules that raise them.

Each message names the file or key at fault and the fix, on one line, and formats user data
only through :func:`capped`.
"""

from __future__ import annotations

import reprlib
from pathlib import Path
from typing import Any

MAX_SHOWN_CHARS = 160  # what a message shows of one user value
_REPR = reprlib.Repr()
# A YAML alias bomb is a few shared lists nested deep: a bounded depth and width keeps its repr
# a few hundred elements however many it expands to.
_REPR.maxlevel = 3
_REPR.maxdict = _REPR.maxlist = _REPR.maxtuple = _REPR.maxset = 6
_REPR.maxstring = _REPR.maxother = MAX_SHOWN_CHARS


def capped(value: Any, limit: int = MAX_SHOWN_CHARS, *, quoted: bool = True) -> str:
    """``repr(value)`` as an error message may show it: at most ``limit`` characters, and
    never expanding more than a few levels and elements of nested data (``...`` marks what
    is left out), so a message about huge or hostile input costs no time or memory. A string
    with ``quoted=False`` is shown as it is (a path, a name), only shortened."""
    text = value if isinstance(value, str) and not quoted else _REPR.repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


class ConfigError(ValueError):
    """A config problem, with the key, the file and the fix in its one-line message."""


class PathEscapeError(ValueError):
    """A name from a manifest, an id or a folder would reach outside its root."""


class RunLockedError(RuntimeError):
    """Another live process holds the run directory."""


class TrainingError(RuntimeError):
    """Training had to stop (non-finite losses, unreadable data); the message says why."""


class SampleReadError(RuntimeError):
    """A file of a sample could not be read or decoded; the message names the file."""

    def __init__(self, path: str | Path, reason: str) -> None:
        super().__init__(f"{path}: {reason}")
        self.path = Path(path)
        self.reason = reason

    def __reduce__(self) -> tuple:
        # Rebuilt from both fields: a worker process's error reaches its pool's parent whole.
        return type(self), (self.path, self.reason)


class BadSamplesError(ValueError):
    """Samples (or their prediction files) could not be read; names every one of them."""

    def __init__(self, dataset: str, bad: list[str], total: int) -> None:
        super().__init__(
            f"{dataset}: {len(bad)} of {total} samples could not be read: {'; '.join(bad)}. "
            f"Fix or re-download them, or skip them (--skip-bad / on_bad='skip')"
        )
        self.bad = list(bad)


class VideoReadError(OSError):
    """A video cannot be opened or decoded; the message names the file."""


class SkippedInputsError(BadSamplesError):
    """Some inputs could not be used and were skipped, every other one was processed; names the
    first ``show`` of them (each capped), says how many more and the fix."""

    def __init__(self, what: str, bad: list[str], total: int, fix: str, show: int = 5) -> None:
        listed = "; ".join(item[:160] for item in bad[:show])
        more = f" (+{len(bad) - show} more)" if len(bad) > show else ""
        ValueError.__init__(
            self, f"{len(bad)} of {total} {what} were skipped: {listed}{more}. {fix}"
        )
        self.bad = list(bad)
