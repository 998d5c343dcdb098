"""Opening an evaluation dataset as scripts/eval.py and scripts/visualize.py need it: checked to
be complete (docs/design.md §4, §6), with a manifest made from a scan when none exists."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from gp2.data.adapters._evalbase import EvalDepthDataset
from gp2.data.build import build_dataset
from gp2.data.manifest import resolve_manifest, write_manifest
from gp2.registry import DATASETS


def open_eval_dataset(
    name: str,
    root: str | Path | None = None,
    split: str | None = None,
    *,
    allow_partial: bool = False,
    manifest_dir: str | Path | None = None,
    **options: Any,
) -> tuple[Any, str | None]:
    """The evaluation dataset ``name`` over ``root``, checked to be complete.

    An evaluation adapter (an :class:`EvalDepthDataset`, which reports found vs expected
    samples and missing files) with an incomplete split raises ``FileNotFoundError`` unless
    ``allow_partial``, which returns the report as the ``note`` to record. Without a manifest,
    one is made from a scan of ``root`` into ``manifest_dir``. A dataset whose protocol does not
    need a root (``synthetic``) renders its procedural split when ``root`` is None
    (``options``: ``num``, ``size``, ...). Returns ``(dataset, note)``.
    """
    # gp2.evaluation re-exports this function, so importing it at the top would be a cycle.
    from gp2.evaluation.protocols import get_protocol

    if root is None:
        protocol = get_protocol(name)
        if protocol.needs_root:
            raise ValueError(f"dataset {name!r} needs its folder: pass --root {name}=DIR")
        return build_dataset(name, root=None, split=split or protocol.split, **options), None
    split = split or get_protocol(name).split
    adapter = DATASETS.get(name)
    if not issubclass(adapter, EvalDepthDataset):  # e.g. synthetic written by make_synthetic
        return build_dataset(name, root, split, **options), None
    report = adapter.missing_report(root, split)
    if not report.complete and not allow_partial:
        raise FileNotFoundError(
            f"incomplete download: {report}. Complete it, or pass --allow-partial to score "
            f"only the samples found (the summary then records it)."
        )
    note = None if report.complete else str(report)
    try:
        manifest = resolve_manifest(name, split, root)
    except FileNotFoundError:
        if manifest_dir is None:
            raise
        rows = adapter.scan(Path(root), split)
        if not rows:
            raise FileNotFoundError(f"found no {name}/{split} samples under {root}") from None
        path = Path(manifest_dir) / name / f"{split}.txt"
        manifest = write_manifest(path, name, split, adapter.columns, rows, root=str(root))
    return build_dataset(name, root, split, manifest=manifest, **options), note
