"""One evaluation run into an OUT folder, what scripts/eval.py does (docs/design.md §6).

:func:`run_evaluation` looks every benchmark's protocol up once, finds its folder by the data-root
rule and opens its split before anything is scored (a bad root or an incomplete download of the
last benchmark stops the run before the first is scored), claims the OUT folder, then scores each
split (:func:`gp2.evaluation.evaluator.evaluate_dataset`) and writes, atomically:

- ``OUT/<dataset>.csv``: one row per sample;
- ``OUT/summary.json``: ``{"datasets": {dataset: result}, "provenance": {...}}``, rewritten after
  each dataset (a stopped run keeps what it scored), with ``"reference"`` when a published row
  was compared;
- ``OUT/table.md``: the paper's Table 1 layout, values of partially scored splits marked;
- ``OUT/reference.md``: the comparison with the published row, when one was shown;
- ``OUT/manifests/``: manifests made from scans of roots that ship none.
"""

from __future__ import annotations

import shutil
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gp2.evaluation.datasets import EvalDataset, open_eval_dataset, resolve_eval_root
from gp2.evaluation.evaluator import OnBad, evaluate_dataset
from gp2.evaluation.predictions import PredictionSource, PredictionWriter
from gp2.evaluation.protocols import PROTOCOLS, Protocol, get_protocol
from gp2.evaluation.reference import (
    Reference,
    compare_lines,
    comparison,
    partial_compared,
    reference_row,
)
from gp2.evaluation.report import headline_line, results_table, write_rows_csv, write_text
from gp2.fileio import write_json
from gp2.provenance import provenance, sha256_file

SUMMARY_FILE = "summary.json"
TABLE_FILE = "table.md"
REFERENCE_FILE = "reference.md"
MANIFEST_DIR = "manifests"
MAX_LISTED = 5  # stale files named in a refusal


@dataclass(frozen=True)
class EvalRun:
    """One evaluation run: the benchmarks, where they and the results live, how to score them.

    ``roots``: dataset -> folder (``--root`` flags over a config's ``data.roots``; others come
    from ``$GP2_DATA_ROOT``); ``dataset_options``: dataset -> ``build_dataset`` options (the
    procedural synthetic split's ``num``/``size``); ``name``: the row of ``table.md``;
    ``reference``: a source of published rows (``"official"``) to compare with, for the preset
    ``reference_model``; ``provenance``: what summary.json records of the source and the code
    (:func:`eval_provenance`).
    """

    datasets: tuple[str, ...]
    out: Path
    roots: Mapping[str, str | None] = field(default_factory=dict)
    split: str | None = None
    allow_partial: bool = False
    max_samples: int | None = None
    on_bad: OnBad = "raise"
    device: str = "cpu"
    batch_size: int = 1
    progress: bool = True
    dataset_options: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    save_predictions: Path | None = None
    name: str = "gp2"
    alignment: str = "default"
    reference: str | None = None
    reference_model: str | None = None
    allow_partial_reference: bool = False
    overwrite: bool = False
    provenance: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.max_samples is not None and self.max_samples < 1:
            raise ValueError(f"max_samples must be >= 1 (or None: all), got {self.max_samples}")
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {self.batch_size}")


def eval_provenance(
    source: PredictionSource,
    *,
    checkpoint: str | Path | None = None,
    model_name: str | None = None,
    weights: str | Path | None = None,
) -> dict[str, Any]:
    """Where a run's numbers come from: the checkpoint (or model name and weights) with its
    sha256, or the predictions folder and its space; the network's short side (None for
    files); gp2's commit, the package versions and the date (``gp2.provenance.provenance``)."""
    if source.directory is not None:
        block: dict[str, Any] = {"predictions": str(source.directory), "space": str(source.space)}
    else:
        block = {} if model_name is None else {"model": model_name}
        for key, path in (("checkpoint", checkpoint), ("weights", weights)):
            if path is not None:
                block |= {key: str(path), f"{key}_sha256": sha256_file(path)}
    block["short_side"] = None if source.model is None else source.short_side
    return block | provenance()


def eval_outputs(out: Path) -> list[Path]:
    """The results of gp2's file naming an evaluation left in ``out`` (not ``manifests/``: scans
    that a run rewrites whenever it needs them, and never reads back)."""
    names = [SUMMARY_FILE, TABLE_FILE, REFERENCE_FILE, *(f"{name}.csv" for name in PROTOCOLS)]
    return [out / name for name in names if (out / name).is_symlink() or (out / name).is_file()]


def claim_out_dir(out: Path, overwrite: bool = False) -> None:
    """Make ``out`` ready for a run: refuse a folder holding another evaluation's results
    (``ValueError`` naming it and the flag) unless ``overwrite``, which removes those and the
    scanned ``manifests/`` (and nothing else) first."""
    stale = eval_outputs(out)
    if stale and not overwrite:
        listed = ", ".join(path.name for path in stale[:MAX_LISTED])
        more = f" and {len(stale) - MAX_LISTED} more" if len(stale) > MAX_LISTED else ""
        raise ValueError(
            f"--out {out} holds another evaluation's results ({listed}{more}): pass --overwrite "
            "to replace them, or choose another --out"
        )
    if overwrite:
        for path in stale:
            path.unlink()
        if (out / MANIFEST_DIR).is_dir() and not (out / MANIFEST_DIR).is_symlink():
            shutil.rmtree(out / MANIFEST_DIR)
    out.mkdir(parents=True, exist_ok=True)


def _stderr(line: str) -> None:
    print(line, file=sys.stderr)


def run_evaluation(
    run: EvalRun,
    source: PredictionSource,
    log: Callable[[str], None] = print,
    warn: Callable[[str], None] = _stderr,
) -> dict[str, Any]:
    """Score ``source`` on every benchmark of ``run`` and write the OUT folder (see the module
    docstring); ``log`` gets one line per dataset, the table and the comparison, ``warn`` the
    partial splits and skipped samples. Returns the content of summary.json.

    A published row is not compared with a partially scored split (a ``ValueError`` before any
    scoring) unless ``run.allow_partial_reference``; the comparison then marks it."""
    protocols = [get_protocol(name) for name in run.datasets]
    roots = {protocol.name: resolve_eval_root(protocol, run.roots) for protocol in protocols}
    reference = None
    if run.reference is not None:
        reference = reference_row(run.reference, run.reference_model or "")
    claim_out_dir(run.out, run.overwrite)
    opened = [_open(run, protocol, roots[protocol.name]) for protocol in protocols]
    for split in opened:
        if split.incomplete:
            warn(f"warning: scoring a partial split: {split.incomplete}")
    if reference is not None and not run.allow_partial_reference:
        _refuse_partial_reference(run, reference, opened)
    results: dict[str, Any] = {}
    summary: dict[str, Any] = {"datasets": results, "provenance": dict(run.provenance)}
    for split in opened:
        name = split.protocol.name
        saved = run.save_predictions
        writers = [] if saved is None else [PredictionWriter(saved, name)]
        results[name], rows = evaluate_dataset(
            split, source, device=run.device, batch_size=run.batch_size, progress=run.progress,
            max_samples=run.max_samples, on_bad=run.on_bad, consumers=writers,
        )  # fmt: skip
        for line in results[name].get("bad_samples", []):
            warn(f"warning: skipped {name} {line}")
        write_rows_csv(run.out / f"{name}.csv", rows)
        write_json(run.out / SUMMARY_FILE, summary)
        log(f"{name}: {headline_line(results[name])}")
    table = results_table({run.name: results}, alignment=run.alignment)
    write_text(run.out / TABLE_FILE, table)
    log(table)
    if run.reference is not None and reference is None:
        log(f"{run.reference} publishes no row for {run.reference_model!r}")
    elif reference is not None:
        lines = compare_lines(reference, results)
        summary["reference"] = {"name": run.reference, **comparison(reference, results)}
        write_json(run.out / SUMMARY_FILE, summary)
        write_text(run.out / REFERENCE_FILE, "\n".join(lines) + "\n")
        log("\n".join(lines))
    return summary


def _open(run: EvalRun, protocol: Protocol, root: str | None) -> EvalDataset:
    options = run.dataset_options.get(protocol.name, {})
    return open_eval_dataset(
        protocol, root, run.split, allow_partial=run.allow_partial,
        manifest_dir=run.out / MANIFEST_DIR, **options,
    )  # fmt: skip


def _refuse_partial_reference(run: EvalRun, reference: Reference, opened: list[EvalDataset]):
    partial = {split.protocol.name: split.partial(run.max_samples) for split in opened}
    names = partial_compared(reference, partial)
    if names:
        raise ValueError(
            f"--reference {run.reference}: {', '.join(names)} would be scored on part of the "
            "split (an incomplete download or --max-samples), the published row on all of it; "
            "pass --allow-partial-reference to show the difference anyway, marked partial"
        )
