"""The command lines' error contract: a user error is one line on stderr and an exit code that
names its class; ``--debug`` shows the traceback instead.

Every script ends with ``raise SystemExit(run(main))``; its ``main(argv)`` stays a plain function
that raises (so tests and other code can call it). The exit codes are :data:`EXIT_CODES` (2 is
argparse's usage error; 130 an interrupt; a training stopped by a signal exits 128 + signal).
An ``OSError`` from the system (a full disk, a read-only file system, a name too long) becomes
one line naming the file, the system's reason and the fix (:data:`OS_FIXES`).
"""

from __future__ import annotations

import errno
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
    (OSError, 12, "file system"),
    (ValueError, 10, "bad input"),
    (TypeError, 10, "bad input"),
    (KeyError, 11, "unknown name"),
)
INTERRUPTED = 130  # 128 + SIGINT, as a shell reports Ctrl-C
MAX_LINE_CHARS = 2000  # an error line never floods the terminal, whatever it quotes
# What to do about an OSError, by errno (the message names the file and the system's reason).
OS_FIXES = {
    errno.ENOSPC: "free space on that file system (old runs; fewer step_*.pt with "
    "train.keep_last) or point train.run_dir / --out at another disk",
    errno.EDQUOT: "your disk quota is used up: free space or write elsewhere",
    errno.EROFS: "that file system is read-only: set train.run_dir / --out to a writable folder",
    errno.ENAMETOOLONG: "a name is longer than the file system allows (255 bytes per part): "
    "shorten it (a manifest entry: fix the file name and re-run make_manifest.py)",
    errno.EFBIG: "the file would exceed the file-size limit (ulimit -f) or what the file "
    "system allows: raise the limit or write to another file system",
    errno.EMFILE: "too many open files: raise the limit (ulimit -n) or lower data.num_workers",
    errno.ENFILE: "the system ran out of file handles: close other programs or lower "
    "data.num_workers",
    errno.EIO: "the device reported an I/O error: check the disk (dmesg) and its connection",
    errno.ESTALE: "a network file system lost the file: remount it and rerun",
    errno.ENOTDIR: "a part of the path is a file, not a folder: fix the path",
    errno.EISDIR: "that is a folder, not a file: fix the path",
    errno.ELOOP: "the path has a symlink loop: fix the link",
    errno.EACCES: "check the permissions of the file and its folders",
    errno.EPERM: "the operation is not permitted there: check permissions and mount options",
}


def exit_code(err: BaseException) -> int | None:
    """The exit code of a user error, or None for anything else (a bug: keep its traceback)."""
    for cls, code, _ in EXIT_CODES:
        if isinstance(err, cls):
            return code
    return None


def one_line(err: BaseException) -> str:
    """The error's message on one line (a ``KeyError`` without its quotes; an ``OSError``
    with its file, reason and fix), at most :data:`MAX_LINE_CHARS` characters."""
    if isinstance(err, OSError) and err.errno is not None:
        text = os_error_text(err)
    elif isinstance(err, KeyError) and err.args:
        text = str(err.args[0])
    else:
        text = str(err)
    line = " ".join((text or type(err).__name__).split())
    return line if len(line) <= MAX_LINE_CHARS else line[: MAX_LINE_CHARS - 3] + "..."


def os_error_text(err: OSError) -> str:
    """``<file>: <reason> [ENAME]; <fix>`` for a system error (the file as the call named it)."""
    files = [str(f) for f in (err.filename, err.filename2) if f is not None]
    where = " -> ".join(files) or "(no file named)"
    reason = err.strerror or str(err)
    name = errno.errorcode.get(err.errno, str(err.errno))
    fix = OS_FIXES.get(err.errno, "check the path and the file system it is on")
    return f"{where}: {reason} [{name}]; {fix}"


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
