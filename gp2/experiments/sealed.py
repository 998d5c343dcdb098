"""Sealed test splits: each final claim's test scenes, named before they were first scored
(docs/design.md §9, "sealed test splits").

``docs/results/sealed_splits.json`` is committed before a claim's runs are scored on their split
and names, per claim, the splits it is scored on (synthetic split ``test`` with a base seed no
development run has used: :func:`gp2.data.synthetic.writer.scene_seed` keeps base seeds
disjoint), the commit its recipes were frozen at, and its headline runs. Development, tuning
and in-training validation use split ``val``; a claim's result JSON carries :func:`provenance`:
the split's seed, the frozen commit and when the split was first scored.
"""

from __future__ import annotations

import datetime
import json
from pathlib import Path
from typing import Any

from gp2.errors import ConfigError
from gp2.provenance import REPO_ROOT

SEALED_FILE = REPO_ROOT / "docs" / "results" / "sealed_splits.json"
# The one split name final claims are scored on; everything else develops on "val".
SEALED_SPLIT = "test"
DEVELOPMENT_SPLIT = "val"


def sealed_splits(path: Path | None = None) -> dict[str, Any]:
    """The committed file (``path``, default :data:`SEALED_FILE`): ``{"splits": {name: spec},
    "claims": {claim: record}}``."""
    path = Path(path or SEALED_FILE)
    if not path.is_file():
        raise ConfigError(f"{path}: the sealed test splits file is missing; restore it from git")
    return json.loads(path.read_text(encoding="utf-8"))


def claim_record(claim: str, path: Path | None = None) -> dict[str, Any]:
    """The record of ``claim`` (``frozen_commit``, ``splits``, ``headline``, ...)."""
    path = Path(path or SEALED_FILE)
    claims = sealed_splits(path)["claims"]
    if claim not in claims:
        raise ConfigError(f"{path}: no sealed claim {claim!r}; known: {sorted(claims)}")
    return claims[claim]


def split_spec(name: str, path: Path | None = None) -> dict[str, Any]:
    """The sealed split ``name``: ``dataset``, ``split``, ``seed``, ``num``, ``size``, ``kinds``,
    ``preset``, and the claims scored on it."""
    path = Path(path or SEALED_FILE)
    splits = sealed_splits(path)["splits"]
    if name not in splits:
        raise ConfigError(f"{path}: no sealed split {name!r}; known: {sorted(splits)}")
    return splits[name]


def utc_now() -> str:
    """Now, UTC, to the second (ISO 8601): when a split is scored."""
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def provenance(claim: str, scored_utc: list[str], path: Path | None = None) -> dict[str, Any]:
    """What a result JSON of ``claim`` records about its sealed splits: each split's spec
    (seed included), the commit the recipes were frozen at, the commit that sealed them, and
    ``first_scored_utc`` and ``last_scored_utc``, the earliest and the latest of ``scored_utc``
    (the times its runs were scored: a rescore after a change of metric keeps the first)."""
    path = Path(path or SEALED_FILE)
    record = claim_record(claim, path)
    return {
        "claim": claim,
        "splits": {name: split_spec(name, path) for name in record["splits"]},
        "frozen_commit": record["frozen_commit"],
        "first_scored_utc": min(scored_utc) if scored_utc else None,
        "last_scored_utc": max(scored_utc) if scored_utc else None,
        "sealed_file": str(path.relative_to(REPO_ROOT) if path.is_relative_to(REPO_ROOT) else path),
    }


def scored_before(path: Path, *keys: str) -> list[str]:
    """When a sealed split was scored before, as the results file at ``path`` records it in its
    :func:`provenance` (found under ``keys``, default ``"sealed"``): a rescore keeps the split's
    first scoring time. Empty when there is no such file or record."""
    if not Path(path).is_file():
        return []
    record: Any = json.loads(Path(path).read_text(encoding="utf-8"))
    for key in keys or ("sealed",):
        record = record.get(key) if isinstance(record, dict) else None
    first = record.get("first_scored_utc") if isinstance(record, dict) else None
    return [first] if first else []
