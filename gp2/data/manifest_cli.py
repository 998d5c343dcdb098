"""Scan a dataset folder as extracted and write its manifest.

    python scripts/make_manifest.py DATASET --root DIR [--split SPLIT] [--out-dir DIR]
        [--workers N] [--shard I/N | --merge] [--threads T]

Writes ``<out-dir>/<DATASET>/<SPLIT>.txt`` with paths relative to ``--root`` (default: next to
the data, ``DIR/.gp2_manifests/``, or the cache ``$GP2_CACHE/manifests/`` when ``DIR`` is not
writable; see ``gp2.data.manifest``). The adapter's scan decides which files form a sample.

Scans with per-item work (holopix50k: stereo matching per pair) scale out (``gp2.data.shards``):
``--workers N`` runs them on ``N`` processes, ``--shard I/N`` runs the ``I``-th of ``N`` blocks
of the sorted items (one per machine of a job array), and ``--merge`` then writes the manifest
from the ``N`` shards' records (beside the manifest, in ``<SPLIT>.shards/``). A rerun resumes.
Without ``--shard`` the one run is its own shard and writes the manifest at the end.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gp2.data import DepthDataset, dataset_names
from gp2.data.manifest import manifest_write_path, scan_job, write_manifest
from gp2.data.shards import (
    Shard,
    add_shard_arguments,
    kept_rows,
    merge_shards,
    note_counts,
    run_shard,
    shard_from_args,
)
from gp2.registry import DATASETS


def make_manifest(
    name: str,
    root: Path,
    split: str,
    out_dir: Path | None = None,
    *,
    shard: Shard | None = None,
    workers: int = 1,
    threads: int | None = None,
    merge: bool = False,
) -> Path:
    """Scan ``root`` with adapter ``name`` and write the manifest of ``split`` into ``out_dir``
    (default: where ``gp2.data.manifest.manifest_write_path`` says); returns its path.

    With ``shard`` only that shard runs and the path of its progress record is returned;
    ``merge`` runs nothing and writes the manifest from the records of every shard.
    """
    adapter: type[DepthDataset] = DATASETS.get(name)
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"dataset root {root} is not a folder")
    path = (
        manifest_write_path(name, split, root)
        if out_dir is None
        else Path(out_dir) / name / f"{split}.txt"
    )
    job, tasks, work, itemized = scan_job(adapter, root, split, path.with_suffix(".shards"))
    if not merge:
        run_shard(
            job,
            shard or Shard(),
            tasks,
            work,
            workers=workers if itemized else 1,
            threads=threads,
            desc=f"{name}/{split}",
        )
        if shard is not None:
            return job.record_path(shard)
    results = merge_shards(job, None if merge else 1)
    rows = kept_rows(results)
    if itemized:
        print(f"{name}/{split}: kept {len(rows)} of {len(results)}; {note_counts(results)}")
    if not rows:
        raise ValueError(f"found no {name} samples for split {split!r} under {root}")
    expected = adapter.expected_counts.get(split)
    if expected is not None and len(rows) != expected:
        print(
            f"warning: {name}/{split}: found {len(rows)} samples, the split has {expected}",
            file=sys.stderr,
        )
    return write_manifest(path, name, split, adapter.columns, rows, root=str(root.resolve()))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("dataset", help=f"one of: {', '.join(dataset_names())}")
    parser.add_argument("--root", type=Path, required=True, help="the dataset folder as extracted")
    parser.add_argument("--split", default="train")
    parser.add_argument("--out-dir", type=Path, default=None, help="default: beside the data")
    add_shard_arguments(parser)
    args = parser.parse_args(argv)
    shard = shard_from_args(args)
    path = make_manifest(
        args.dataset,
        args.root,
        args.split,
        args.out_dir,
        shard=shard,
        workers=args.workers,
        threads=args.threads,
        merge=args.merge,
    )
    if shard is None:
        print(f"wrote {path}")
    else:
        print(
            f"shard {shard} done ({path}); when all {shard.count} are, rerun this command "
            "with --merge instead of --shard"
        )
    return 0
