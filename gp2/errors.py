"""The error classes of gp2, on the ground floor: every module may raise them, and ``gp2.cli``
maps them to one-line messages and exit codes without importing the modules that raise them.

Each message names the file or key at fault and the fix, on one line.
"""

from __future__ import annotations

from pathlib import Path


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
