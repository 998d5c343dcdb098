"""Where a result came from: the code (gp2's version and git commit), the packages it ran on and
the files it read (sha256), so that a run directory, an evaluation summary or a folder of
predictions says how to reproduce it.
"""

from __future__ import annotations

import datetime
import hashlib
import platform
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("gp2", "torch", "timm", "numpy")
HASH_CHUNK_BYTES = 1 << 20


def git_commit() -> str:
    """HEAD of the checkout gp2 runs from (``+dirty`` with uncommitted changes to tracked
    files), or ``unknown`` outside a git checkout."""
    try:
        head = _git("rev-parse", "--short=12", "HEAD")
        dirty = _git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return f"{head}+dirty" if head and dirty else head or "unknown"


def _git(*args: str) -> str:
    out = subprocess.run(
        ["git", "-C", str(REPO_ROOT), *args], capture_output=True, text=True, timeout=10
    )
    return out.stdout.strip() if out.returncode == 0 else ""


def package_versions() -> dict[str, str]:
    """``{package: version}`` of gp2 and the packages its numbers depend on."""
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    versions["python"] = platform.python_version()
    return versions


def sha256_file(path: str | Path) -> str:
    """The file's sha256, hex."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while chunk := handle.read(HASH_CHUNK_BYTES):
            digest.update(chunk)
    return digest.hexdigest()


def provenance() -> dict[str, Any]:
    """``{commit, versions, date}``: the code and packages of this process, and now (UTC)."""
    now = datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0)
    return {"commit": git_commit(), "versions": package_versions(), "date": now.isoformat()}


def provenance_lines(info: dict[str, Any] | None = None) -> list[str]:
    """:func:`provenance` as ``key: value`` text lines (for a YAML header comment)."""
    info = info or provenance()
    versions = ", ".join(f"{name} {version}" for name, version in info["versions"].items())
    return [f"git commit {info['commit']}", f"versions: {versions}", f"date: {info['date']}"]
