"""Opening a benchmark split for scoring (docs/design.md §4, §6): its folder found by the data-root
rule of ``gp2.config``, its completeness checked against the official split, a manifest made from
a scan when none exists."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gp2.config import DATA_ROOT_ENV, DataConfig, load_config, resolve_root
from gp2.data.adapters._evalbase import EvalDepthDataset, MissingReport
from gp2.data.build import build_dataset
from gp2.data.manifest import resolve_manifest, write_manifest
from gp2.errors import ConfigError
from gp2.evaluation.protocols import Protocol, get_protocol
from gp2.registry import DATASETS
from gp2.structures import Sample


@dataclass(frozen=True)
class EvalDataset:
    """One benchmark split opened for scoring: its ``protocol``, the ``dataset`` serving its
    samples and the ``report`` of how complete the download is (None where nothing is checked:
    a procedural split, or a folder written by ``make_synthetic``)."""

    protocol: Protocol
    dataset: Sequence[Sample]
    report: MissingReport | None = None

    @property
    def num_official(self) -> int | None:
        """The split's official number of samples (what the download is checked against; a
        split without a check, procedural, is all it serves), None where none is published."""
        return len(self.dataset) if self.report is None else self.report.expected

    @property
    def incomplete(self) -> str | None:
        """The completeness report of a partial download ("found N of M ..."), else None."""
        return None if self.report is None or self.report.complete else str(self.report)

    def partial(self, max_samples: int | None = None) -> str | None:
        """Why scoring the first ``max_samples`` samples (None: all) scores less than the whole
        official split, or None when it scores all of it."""
        notes = [self.incomplete] if self.incomplete else []
        if max_samples is not None and max_samples < len(self.dataset):
            notes.append(f"first {max_samples} of {len(self.dataset)} samples")
        return "; ".join(notes) or None


def check_root_folder(name: str, root: str | Path) -> None:
    """``FileNotFoundError`` unless the root of dataset ``name`` is a folder."""
    if not Path(root).is_dir():
        raise FileNotFoundError(
            f"root {root} of dataset {name!r} is not a folder: pass --root {name}=DIR, the "
            "folder its download was extracted to"
        )


def explicit_roots(
    items: Sequence[str] = (), config: str | Path | None = None
) -> dict[str, str | None]:
    """Roots by dataset given outright: ``NAME=DIR`` ``items`` (``--root``) over the
    ``data.roots`` of ``config`` (a config file or name, ``gp2.config.load_config``)."""
    roots = dict(load_config(config).data.roots) if config is not None else {}
    for item in items:
        name, sep, root = item.partition("=")
        if not sep or not name or not root:
            raise ValueError(f"--root takes NAME=DIR, got {item[:200]!r}")
        roots[name] = root
    return roots


def resolve_eval_root(protocol: Protocol, roots: Mapping[str, str | None]) -> str | None:
    """The folder of the benchmark of ``protocol`` by the data-root rule of
    ``gp2.config.resolve_root``: ``roots`` (``--root`` flags over a config's ``data.roots``;
    null: none needed), then ``$GP2_DATA_ROOT/<name>``. A procedural benchmark (``synthetic``)
    that no folder holds gets None (it is rendered); any other without a folder is an error."""
    name = protocol.name
    if roots.get(name) is not None:
        check_root_folder(name, roots[name])
    try:
        return resolve_root(DataConfig(train=(), roots=dict(roots)), name)
    except ConfigError:
        if not protocol.needs_root:
            return None
        if os.environ.get(DATA_ROOT_ENV):
            raise  # the rule's own message names $GP2_DATA_ROOT/<name>
        raise ConfigError(
            f"dataset {name!r} needs its folder: pass --root {name}=DIR, set data.roots.{name} "
            f"in --config, or set {DATA_ROOT_ENV} to the folder that holds {name}/"
        ) from None


def open_eval_dataset(
    protocol: str | Protocol,
    root: str | Path | None = None,
    split: str | None = None,
    *,
    allow_partial: bool = False,
    manifest_dir: str | Path | None = None,
    **options: Any,
) -> EvalDataset:
    """The benchmark split of ``protocol`` (a name or a :class:`Protocol`, whose ``split`` is the
    default) over ``root``, checked to be complete.

    An evaluation adapter (an ``EvalDepthDataset``, which reports found vs expected samples and
    missing files) with an incomplete split raises ``FileNotFoundError`` unless
    ``allow_partial``; the result's ``report`` then records it. Without a manifest, one is made
    from a scan of ``root`` into ``manifest_dir``. A benchmark that needs no root
    (``synthetic``) renders its procedural split when ``root`` is None (``options``: ``num``,
    ``size``, ... of ``build_dataset``).
    """
    protocol = protocol if isinstance(protocol, Protocol) else get_protocol(protocol)
    name, split = protocol.name, split or protocol.split
    if root is None:
        if protocol.needs_root:
            raise ValueError(f"dataset {name!r} needs its folder: pass --root {name}=DIR")
        return EvalDataset(protocol, build_dataset(name, root=None, split=split, **options))
    check_root_folder(name, root)
    adapter = DATASETS.get(name)
    if not issubclass(adapter, EvalDepthDataset):  # e.g. synthetic written by make_synthetic
        return EvalDataset(protocol, build_dataset(name, root, split, **options))
    report = adapter.missing_report(root, split)
    if not report.complete and not allow_partial:
        raise FileNotFoundError(
            f"incomplete download: {report}. Complete it, or pass --allow-partial to score "
            f"only the samples found (the summary then records it)."
        )
    manifest = _manifest(adapter, split, root, manifest_dir)
    dataset = build_dataset(name, root, split, manifest=manifest, **options)
    return EvalDataset(protocol, dataset, report)


def _manifest(adapter: Any, split: str, root: str | Path, manifest_dir: str | Path | None) -> Path:
    """The split's manifest, or one written into ``manifest_dir`` from a scan of ``root``."""
    name = adapter.name
    try:
        return resolve_manifest(name, split, root)
    except FileNotFoundError:
        if manifest_dir is None:
            raise
    rows = adapter.scan(Path(root), split)
    if not rows:
        raise FileNotFoundError(f"found no {name}/{split} samples under {root}")
    path = Path(manifest_dir) / name / f"{split}.txt"
    return write_manifest(path, name, split, adapter.columns, rows, root=str(root))
