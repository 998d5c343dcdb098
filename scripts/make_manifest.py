"""Scan a dataset folder as extracted and write its manifest.

    python scripts/make_manifest.py DATASET --root DIR [--split SPLIT] [--out-dir DIR]

Writes ``<out-dir>/<DATASET>/<SPLIT>.txt`` with paths relative to ``--root`` (default: next to
the data, ``DIR/.gp2_manifests/``, or the cache ``$GP2_CACHE/manifests/`` when ``DIR`` is not
writable; see ``gp2.data.manifest``). The adapter's ``scan`` decides which files form a sample.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gp2.cli import run
from gp2.data import DepthDataset, dataset_names
from gp2.data.manifest import manifest_write_path, write_manifest
from gp2.registry import DATASETS


def make_manifest(name: str, root: Path, split: str, out_dir: Path | None = None) -> Path:
    """Scan ``root`` with adapter ``name`` and write the manifest of ``split`` into ``out_dir``
    (default: where ``gp2.data.manifest.manifest_write_path`` says); returns its path."""
    adapter: type[DepthDataset] = DATASETS.get(name)
    if not root.is_dir():
        raise FileNotFoundError(f"dataset root {root} is not a folder")
    rows = adapter.scan(root, split)
    if not rows:
        raise ValueError(f"found no {name} samples for split {split!r} under {root}")
    expected = adapter.expected_counts.get(split)
    if expected is not None and len(rows) != expected:
        print(
            f"warning: {name}/{split}: found {len(rows)} samples, the split has {expected}",
            file=sys.stderr,
        )
    path = (
        manifest_write_path(name, split, root)
        if out_dir is None
        else out_dir / name / f"{split}.txt"
    )
    return write_manifest(path, name, split, adapter.columns, rows, root=str(root.resolve()))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", help=f"one of: {', '.join(dataset_names())}")
    parser.add_argument("--root", type=Path, required=True, help="the dataset folder as extracted")
    parser.add_argument("--split", default="train")
    parser.add_argument("--out-dir", type=Path, default=None, help="default: beside the data")
    args = parser.parse_args(argv)
    path = make_manifest(args.dataset, args.root, args.split, args.out_dir)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run(main))
