"""The training engine's own error, importable without the trainer (for ``gp2.cli``)."""

from __future__ import annotations


class TrainingError(RuntimeError):
    """Training had to stop (non-finite losses, unreadable data); the message says why."""
