"""The one path-containment rule: every file gp2 reads or writes on behalf of a manifest, an id or
a predictions folder stays under its root.

A manifest, a prediction id or a folder of saved maps comes from outside (a download, another
method's output, a hostile user), so a name in it is data, not a path to trust: ``..``, an
absolute path or a symlink that points out of the folder would otherwise read or overwrite any
file the process can reach. :func:`contained` resolves the path (symlinks included) and refuses
whatever lands outside the resolved root; :func:`check_relative_name` validates an id before it
becomes a file name.
"""

from __future__ import annotations

import os
from pathlib import Path, PurePosixPath

from gp2.errors import PathEscapeError


def check_relative_name(name: str, what: str = "name") -> str:
    """``name`` itself when it is a plain relative name (``a/b.png``): not empty, not absolute,
    no ``..`` part, no NUL or backslash; ``PathEscapeError`` naming ``what`` otherwise."""
    text = str(name)
    parts = PurePosixPath(text).parts
    reason = None
    if not text or not parts:
        reason = "is empty"
    elif "\0" in text or "\\" in text:
        reason = "holds a NUL or a backslash"
    elif text.startswith("/") or PurePosixPath(text).is_absolute() or Path(text).is_absolute():
        reason = "is absolute"
    elif ".." in parts:
        reason = "climbs out with '..'"
    if reason is not None:
        raise PathEscapeError(
            f"{what} {text!r} {reason}; it must be a relative path under its root"
        )
    return text


def contained(root: str | Path, name: str, what: str = "path") -> Path:
    """``root / name`` once ``name`` is checked (:func:`check_relative_name`) and the resolved
    path, symlinks followed, is still under the resolved ``root``; ``PathEscapeError`` naming
    ``what`` otherwise. The unresolved ``root / name`` is returned, so messages keep the names
    the user gave."""
    check_relative_name(name, what)
    path = Path(root) / name
    real_root = Path(os.path.realpath(root))
    real = Path(os.path.realpath(path))
    if real != real_root and real_root not in real.parents:
        raise PathEscapeError(f"{what} {name!r} resolves to {real}, outside {real_root}")
    return path
