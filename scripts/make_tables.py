"""Regenerate the tables in README.md and docs/*.md from the committed docs/results/*.json.

python scripts/make_tables.py           # rewrite the marked blocks in place
python scripts/make_tables.py --check   # exit 1 if a committed table differs from its JSON
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gp2.experiments.doc_tables import fill_tables
from gp2.fileio import write_text_atomic
from gp2.tables import doc_files

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--check", action="store_true", help="compare instead of writing")
    args = parser.parse_args(argv)
    stale = []
    for doc in doc_files(ROOT):
        text = doc.read_text(encoding="utf-8")
        fresh = fill_tables(text, ROOT / "docs" / "results")
        if fresh != text:
            stale.append(doc)
            if not args.check:
                write_text_atomic(doc, fresh)
    for doc in stale:
        print(f"{doc.relative_to(ROOT)}: {'differs from' if args.check else 'regenerated from'} "
              "docs/results/*.json")  # fmt: skip
    return 1 if args.check and stale else 0


if __name__ == "__main__":
    sys.exit(main())
