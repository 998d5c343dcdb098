"""Manifests: the file lists that tie a dataset split to the files of a dataset as extracted.

A manifest is a text file ``<dataset>/<split>.txt``: ``# key: value`` header lines (dataset, split,
count, columns, gp2_version, root), then one sample per line, its columns separated by tabs, each
a path relative to the dataset root (or a plain value such as a frame id).

Manifests live with the data, never in the package: :func:`manifest_write_path` puts the one of a
root at ``<root>/.gp2_manifests/<dataset>/<split>.txt``, or, when the root is not writable, in
the cache ``$GP2_CACHE/manifests/`` (default ``~/.cache/gp2/manifests/``) under a folder named
by the root's name and a hash of its resolved path. Lookup order for :func:`resolve_manifest`:
an explicit path, ``$GP2_MANIFEST_DIR``, ``<root>/data_manifests`` (datasets written with their
own manifest: synthetic scenes, stereo movies), ``<root>/.gp2_manifests``, then the cache.

The repository's ``data_manifests/official/<dataset>_<split>.txt`` hold the official sample ids
of the evaluation splits (:func:`official_ids`), which the completeness check compares against.

:func:`scan_job` turns an adapter's scan into a shardable job (``gp2.data.shards``). An adapter
with per-item work (Holopix50k's stereo matching, MegaDepth's depth check) opts in with three
classmethods: ``scan_items(root, split)`` (the item keys, in manifest order), ``scan_item(root,
split, item)`` (an ``ItemResult``: the row, or None and why it is left out) and
``scan_settings()`` (what the results depend on). Any other scan is a listing: its rows are the
items, recorded as they are.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import gp2
from gp2.data.shards import ItemResult, ShardJob, Tasks
from gp2.errors import capped
from gp2.fileio import write_text_atomic

MANIFEST_FOLDER = ".gp2_manifests"  # beside the data, inside the dataset root
OWN_MANIFEST_FOLDER = "data_manifests"  # what writers of whole datasets put in their root
OFFICIAL_LIST_DIR = Path(__file__).resolve().parents[2] / "data_manifests" / "official"


@dataclass
class Manifest:
    """A parsed manifest: header fields, column names and rows (``dict`` column -> value)."""

    dataset: str
    split: str
    columns: tuple[str, ...]
    rows: list[dict[str, str]]
    header: dict[str, str] = field(default_factory=dict)
    path: Path | None = None
    line_numbers: list[int] = field(default_factory=list)
    """The file line of each row (1-based), so errors can name the line."""

    def __len__(self) -> int:
        return len(self.rows)


def write_manifest(
    path: str | Path,
    dataset: str,
    split: str,
    columns: tuple[str, ...] | list[str],
    rows: list[dict[str, str]],
    **extra_header: str,
) -> Path:
    """Write a manifest atomically (``gp2.fileio``) and return its path."""
    path = Path(path)
    columns = tuple(columns)
    header = {
        "dataset": dataset,
        "split": split,
        "count": str(len(rows)),
        "columns": "\t".join(columns),
        "gp2_version": gp2.__version__,
        **{k: str(v) for k, v in extra_header.items()},
    }
    lines = [f"# {key}: {value}" for key, value in header.items()]
    for row in rows:
        values = [str(row[c]) for c in columns]
        if any("\t" in v or "\n" in v for v in values):
            raise ValueError(f"manifest values may not contain tabs or newlines: {capped(values)}")
        lines.append("\t".join(values))
    write_text_atomic(path, "\n".join(lines) + "\n")
    return path


def read_manifest(path: str | Path) -> Manifest:
    """Parse a manifest written by :func:`write_manifest`; malformed lines raise ``ValueError``."""
    path = Path(path)
    header: dict[str, str] = {}
    rows: list[dict[str, str]] = []
    line_numbers: list[int] = []
    columns: tuple[str, ...] = ()
    for line_no, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        if line.startswith("#"):
            key, _, value = line[1:].partition(":")
            header[key.strip()] = value.strip()
            if key.strip() == "columns":
                columns = tuple(value.strip().split("\t"))
            continue
        if not columns:
            raise ValueError(f"{path}:{line_no}: sample line before the '# columns:' header")
        values = line.split("\t")
        if len(values) != len(columns):
            raise ValueError(
                f"{path}:{line_no}: expected {len(columns)} tab-separated columns "
                f"{capped(columns)}, got {len(values)}"
            )
        rows.append(dict(zip(columns, values)))
        line_numbers.append(line_no)
    count = header.get("count")
    if count is not None and (not count.isdigit() or int(count) != len(rows)):
        raise ValueError(
            f"{path}: header says count {capped(count)} but holds {len(rows)} samples; "
            f"re-run make_manifest.py"
        )
    return Manifest(
        dataset=header.get("dataset", ""),
        split=header.get("split", ""),
        columns=columns,
        rows=rows,
        header=header,
        path=path,
        line_numbers=line_numbers,
    )


def cache_root() -> Path:
    """The gp2 cache folder: ``$GP2_CACHE``, else ``~/.cache/gp2``."""
    return Path(os.environ.get("GP2_CACHE") or Path.home() / ".cache" / "gp2")


def cached_manifest_dir(root: str | Path) -> Path:
    """The cache folder of the manifests of ``root``: its name plus a hash of its resolved path,
    so two roots of one name never share manifests."""
    resolved = Path(root).resolve()
    key = hashlib.sha1(str(resolved).encode()).hexdigest()[:12]
    return cache_root() / "manifests" / f"{resolved.name or 'root'}-{key}"


def manifest_candidates(dataset: str, split: str, root: str | Path | None) -> list[Path]:
    """Where :func:`resolve_manifest` looks, in order."""
    relative = Path(dataset) / f"{split}.txt"
    places = []
    if os.environ.get("GP2_MANIFEST_DIR"):
        places.append(Path(os.environ["GP2_MANIFEST_DIR"]) / relative)
    if root is not None:
        places.append(Path(root) / OWN_MANIFEST_FOLDER / relative)
        places.append(Path(root) / MANIFEST_FOLDER / relative)
        places.append(cached_manifest_dir(root) / relative)
    return places


def manifest_write_path(dataset: str, split: str, root: str | Path) -> Path:
    """Where a manifest made for ``root`` goes: ``<root>/.gp2_manifests/`` when the root is
    writable, else the cache (both are places :func:`resolve_manifest` looks)."""
    relative = Path(dataset) / f"{split}.txt"
    beside = Path(root) / MANIFEST_FOLDER
    writable = beside.is_dir() and os.access(beside, os.W_OK)
    if writable or (not beside.exists() and os.access(root, os.W_OK)):
        return beside / relative
    return cached_manifest_dir(root) / relative


def official_ids(dataset: str, split: str, folder: str | Path | None = None) -> list[str] | None:
    """The official sample ids of ``dataset``/``split`` from ``<folder>/<dataset>_<split>.txt``
    (default folder :data:`OFFICIAL_LIST_DIR`; one id per line, ``#`` lines are comments), or
    None when there is no such list."""
    path = Path(OFFICIAL_LIST_DIR if folder is None else folder) / f"{dataset}_{split}.txt"
    if not path.is_file():
        return None
    lines = (line.strip() for line in path.read_text(encoding="utf-8").splitlines())
    return [line for line in lines if line and not line.startswith("#")]


def resolve_manifest(
    dataset: str, split: str, root: str | Path | None, manifest: str | Path | None = None
) -> Path:
    """The manifest file for ``dataset``/``split``; ``FileNotFoundError`` saying how to make it."""
    if manifest is not None:
        if not Path(manifest).is_file():
            raise FileNotFoundError(f"manifest {manifest} does not exist")
        return Path(manifest)
    candidates = manifest_candidates(dataset, split, root)
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    looked = ", ".join(str(c) for c in candidates)
    raise FileNotFoundError(
        f"no manifest for dataset {dataset!r} split {split!r} (looked in {looked}). "
        f"Make one with: python scripts/make_manifest.py {dataset} --root {root or 'DIR'} "
        f"--split {split}"
    )


def _listed(row: dict[str, str]) -> ItemResult:
    return ItemResult(row, "listed")


def scan_job(
    adapter: Any, root: Path, split: str, folder: Path
) -> tuple[ShardJob, Tasks, Callable[[Any], ItemResult], bool]:
    """The scan of ``adapter`` over ``root``/``split`` as a job whose records go in ``folder``:
    ``(job, tasks, work, itemized)``; ``itemized`` is False for a listing (no per-item work,
    so no process pool is worth starting)."""
    root = Path(root)
    settings = {"dataset": adapter.name, "split": split, "columns": list(adapter.columns)}
    if hasattr(adapter, "scan_items"):
        items = tuple(adapter.scan_items(root, split))
        settings.update(adapter.scan_settings())
        work: Callable[[Any], ItemResult] = partial(adapter.scan_item, root, split)
        payloads: tuple[Any, ...] = items
    else:
        rows = adapter.scan(root, split)
        payloads = tuple({c: str(row[c]) for c in adapter.columns} for row in rows)
        items = tuple("\t".join(row.values()) for row in payloads)
        work = _listed
    job = ShardJob(Path(folder), items, settings, name=f"{adapter.name}/{split}")

    def tasks(positions: list[int]):
        return ((at, payloads[at]) for at in positions)

    return job, tasks, work, hasattr(adapter, "scan_items")
