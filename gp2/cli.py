"""The command lines' error contract: a user error is one line on stderr and an exit code that
names its class; ``--debug`` shows the traceback instead.

Every script ends with ``raise SystemExit(run(main))``; its ``main(argv)`` stays a plain function
that raises (so tests and other code can call it). The exit codes are :data:`EXIT_CODES` (2 is
argparse's usage error; 130 an interrupt; a training stopped by a signal exits 128 + signal).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence

from gp2.errors import (
    BadSamplesError,
    ConfigError,
    PathEscapeError,
    RunLockedError,
    SampleReadError,
    TrainingError,
)

DEBUG_FLAG = "--debug"
# (error class, exit code, label); the first matching class wins, so subclasses come first.
EXIT_CODES: tuple[tuple[type[BaseException], int, str], ...] = (
    (ConfigError, 3, "config"),
    (PathEscapeError, 4, "path outside its root"),
    (RunLockedError, 5, "run directory in use"),
    (BadSamplesError, 6, "unreadable samples"),
    (SampleReadError, 6, "unreadable sample"),
    (FileNotFoundError, 7, "missing file"),
    (TrainingError, 8, "training stopped"),
    (PermissionError, 9, "permission"),
    (ValueError, 10, "bad input"),
    (TypeError, 10, "bad input"),
    (KeyError, 11, "unknown name"),
)
INTERRUPTED = 130  # 128 + SIGINT, as a shell reports Ctrl-C


def exit_code(err: BaseException) -> int | None:
    """The exit code of a user error, or None for anything else (a bug: keep its traceback)."""
    for cls, code, _ in EXIT_CODES:
        if isinstance(err, cls):
            return code
    return None


def one_line(err: BaseException) -> str:
    """The error's message on one line (a ``KeyError`` without its quotes)."""
    text = str(err.args[0]) if isinstance(err, KeyError) and err.args else str(err)
    return " ".join((text or type(err).__name__).split())


def run(main: Callable[[list[str]], int], argv: Sequence[str] | None = None) -> int:
    """``main(argv)`` (default ``sys.argv[1:]``, less ``--debug``); a user error becomes
    ``error: <one line>`` on stderr and its exit code."""
    args = list(sys.argv[1:] if argv is None else argv)
    debug = DEBUG_FLAG in args
    args = [a for a in args if a != DEBUG_FLAG]
    try:
        return main(args)
    except KeyboardInterrupt:
        if debug:
            raise
        print("error: interrupted", file=sys.stderr)
        return INTERRUPTED
    except Exception as err:
        code = exit_code(err)
        if debug or code is None:
            raise
        print(f"error: {one_line(err)} (--debug shows the traceback)", file=sys.stderr)
        return code
