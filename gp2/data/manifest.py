"""Manifests: the file lists that tie a dataset split to the files of a dataset as extracted.

A manifest is a text file ``<dataset>/<split>.txt``: ``# key: value`` header lines (dataset, split,
count, columns, gp2_version), then one sample per line, its columns separated by tabs, each a path
relative to the dataset root (or a plain value such as a frame id). Lookup order for
``resolve_manifest``: an explicit path, ``$GP2_MANIFEST_DIR``, ``<root>/data_manifests``, then the
repository's ``data_manifests/``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import gp2

REPO_MANIFEST_DIR = Path(__file__).resolve().parents[2] / "data_manifests"


@dataclass
class Manifest:
    """A parsed manifest: header fields, column names and rows (``dict`` column -> value)."""

    dataset: str
    split: str
    columns: tuple[str, ...]
    rows: list[dict[str, str]]
    header: dict[str, str] = field(default_factory=dict)
    path: Path | None = None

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
    """Write a manifest atomically (temp file + rename) and return its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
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
            raise ValueError(f"manifest values may not contain tabs or newlines: {values}")
        lines.append("\t".join(values))
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, path)
    return path


def read_manifest(path: str | Path) -> Manifest:
    """Parse a manifest written by :func:`write_manifest`; malformed lines raise ``ValueError``."""
    path = Path(path)
    header: dict[str, str] = {}
    rows: list[dict[str, str]] = []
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
                f"{columns}, got {len(values)}"
            )
        rows.append(dict(zip(columns, values)))
    count = header.get("count")
    if count is not None and int(count) != len(rows):
        raise ValueError(f"{path}: header says count {count} but holds {len(rows)} samples")
    return Manifest(
        dataset=header.get("dataset", ""),
        split=header.get("split", ""),
        columns=columns,
        rows=rows,
        header=header,
        path=path,
    )


def manifest_candidates(dataset: str, split: str, root: str | Path | None) -> list[Path]:
    """Where :func:`resolve_manifest` looks, in order."""
    relative = Path(dataset) / f"{split}.txt"
    places = []
    if os.environ.get("GP2_MANIFEST_DIR"):
        places.append(Path(os.environ["GP2_MANIFEST_DIR"]) / relative)
    if root is not None:
        places.append(Path(root) / "data_manifests" / relative)
    places.append(REPO_MANIFEST_DIR / relative)
    return places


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
