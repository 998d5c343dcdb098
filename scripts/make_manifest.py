"""Scan a dataset folder as extracted and write its manifest.

    python scripts/make_manifest.py DATASET --root DIR [--split SPLIT] [--out-dir DIR]
        [--workers N] [--shard I/N | --merge] [--threads T]

What it does and every option: ``gp2/data/manifest_cli.py`` (its docstring, and ``--help``).
"""

from __future__ import annotations

from gp2.cli import run
from gp2.data.manifest_cli import main

if __name__ == "__main__":
    raise SystemExit(run(main))
