"""Score a model, or saved predictions of any method, on a dataset under a benchmark protocol.

In the roles of detectron2's ``DatasetEvaluator`` (docs/design.md §6): :func:`run_on_dataset`
is the loop (prepare each sample, predict a batch, bring each prediction to the GT once) and
hands every ``(sample, prediction)`` to its consumers' ``process``; the evaluator of the
protocol's ground truth (:func:`make_evaluator`: :class:`DatasetEvaluator` for dense depth,
:class:`OrdinalEvaluator` for ordinal pairs; ``reset`` / ``process`` / ``evaluate``) turns them
into per-sample rows (``gp2.evaluation.scoring``) and a summary: means over images
(``gp2.evaluation.metrics``). :func:`evaluate_dataset` scores one opened benchmark split
(``gp2.evaluation.datasets``) from a :class:`~gp2.evaluation.predictions.PredictionSource`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal
from typing import Protocol as TypingProtocol

import numpy as np
import torch
from torch import Tensor
from tqdm import tqdm

from gp2.errors import BadSamplesError, PathEscapeError, SampleReadError
from gp2.evaluation.datasets import EvalDataset
from gp2.evaluation.metrics import (
    DEPTH_METRICS,
    MIN_VALID_PIXELS,
    POINT_METRICS,
    mean_over_images,
    whdr,
)
from gp2.evaluation.predictions import (
    PredictFn,
    PredictionSource,
    Predictor,
    as_predictor,
    model_predictor,
    model_space,
)
from gp2.evaluation.protocols import GroundTruth, Protocol, protocol_for
from gp2.evaluation.scoring import (
    ALIGNMENTS,
    DEFAULT_ALIGNMENT,
    MEDIAN_COLUMNS,
    RowHook,
    align_framed,
    frame_prediction,
    ordinal_row,
    prepare_sample,
    score_aligned,
)
from gp2.structures import PredictionSpace, Sample

ROW_KEYS = ("id", "num_valid")
# What an unreadable sample or prediction file raises (a path escape is never just bad data).
BAD_SAMPLE_ERRORS = (SampleReadError, OSError, ValueError)
OnBad = Literal["raise", "skip"]


class SampleConsumer(TypingProtocol):
    """What the loop feeds: ``process`` gets each prepared sample with its prediction
    ``[1,1,H,W]`` at the GT's resolution, in the evaluation's space."""

    def reset(self) -> None: ...

    def process(self, sample: Sample, prediction: Tensor) -> None: ...

    def evaluate(self) -> dict[str, Any]: ...


def alignment_columns(protocol: Protocol) -> dict[str, tuple[str, str]]:
    """``{row column: (alignment section, metric)}`` of the metrics both alignments report."""
    names = DEPTH_METRICS + (POINT_METRICS if protocol.points else ())
    return {f"{a.value}_{name}": (a.value, name) for a in ALIGNMENTS for name in names}


def summarize(rows: list[dict[str, Any]], protocol: Protocol, space: str) -> dict[str, Any]:
    """``{"scale": {metric: mean}, "scale_shift": {...}, "extra": {column: mean}, ...}`` from
    per-sample rows: means over the images with more than ``MIN_VALID_PIXELS`` valid pixels.
    ``extra`` holds every other numeric column (the built-in geometry metrics, the row hooks'),
    averaged over the images where it is not None (the median for ``MEDIAN_COLUMNS``); a mean
    over no image is None."""
    counts = [row["num_valid"] for row in rows]
    columns = alignment_columns(protocol)
    summary: dict[str, Any] = {a.value: {} for a in ALIGNMENTS}
    for column, (section, name) in columns.items():
        summary[section][name] = mean_over_images([r[column] for r in rows], counts)
    others = [k for k in (rows[0] if rows else {}) if k not in columns and k not in ROW_KEYS]
    summary["extra"] = {
        key: (_median_present if key in MEDIAN_COLUMNS else _mean_present)(rows, key)
        for key in others
    }
    summary["num_samples"] = len(rows)
    summary["num_scored"] = sum(1 for r in rows if r["num_valid"] > MIN_VALID_PIXELS)
    summary["default_alignment"] = DEFAULT_ALIGNMENT[PredictionSpace(space)].value
    summary["headline"] = protocol.headline
    return summary


def _median_present(rows: list[dict[str, Any]], key: str) -> float | None:
    values = [r[key] for r in rows if r[key] is not None and r["num_valid"] > MIN_VALID_PIXELS]
    return float(np.median(values)) if values else None


def _mean_present(rows: list[dict[str, Any]], key: str) -> float | None:
    pairs = [(r[key], r["num_valid"]) for r in rows if r[key] is not None]
    return mean_over_images([v for v, _ in pairs], [n for _, n in pairs])


class DatasetEvaluator:
    """Rows and summary of one dataset under ``protocol``, for predictions in ``space``."""

    def __init__(
        self, protocol: Protocol, space: PredictionSpace | str, row_hooks: Sequence[RowHook] = ()
    ) -> None:
        self.protocol, self.space = protocol, PredictionSpace(space)
        self.row_hooks = tuple(row_hooks)
        self.rows: list[dict[str, Any]] = []

    def reset(self) -> None:
        self.rows = []

    def process(self, sample: Sample, prediction: Tensor) -> None:
        """Score one prediction (``[1,1,H,W]``, from :func:`frame_prediction`)."""
        scored = align_framed(prediction, self.space, sample, self.protocol)
        self.rows.append(score_aligned(scored, self.row_hooks))

    def evaluate(self) -> dict[str, Any]:
        return summarize(self.rows, self.protocol, self.space)


class OrdinalEvaluator:
    """Rows and summary of a dataset with ordinal GT (``GroundTruth.ORDINAL``), with the dense
    summary's shape (``{"scale": {"whdr": v}, "scale_shift": {...}, "extra": {}, ...}``). WHDR
    averages every image's pairs (the official code counts every image)."""

    def __init__(self, protocol: Protocol, space: PredictionSpace | str) -> None:
        if protocol.ground_truth is not GroundTruth.ORDINAL:
            raise ValueError(f"protocol {protocol.name} has {protocol.ground_truth.value} GT")
        self.protocol, self.space = protocol, PredictionSpace(space)
        self.rows: list[dict[str, Any]] = []

    def reset(self) -> None:
        self.rows = []

    def process(self, sample: Sample, prediction: Tensor) -> None:
        self.rows.append(ordinal_row(prediction, self.space, sample))

    def evaluate(self) -> dict[str, Any]:
        summary: dict[str, Any] = {
            a.value: {"whdr": whdr([r[f"{a.value}_whdr"] for r in self.rows])} for a in ALIGNMENTS
        }
        summary["extra"] = {}
        summary["num_samples"] = summary["num_scored"] = len(self.rows)
        summary["default_alignment"] = DEFAULT_ALIGNMENT[self.space].value
        summary["headline"] = self.protocol.headline
        return summary


def make_evaluator(
    protocol: Protocol, space: PredictionSpace | str, row_hooks: Sequence[RowHook] = ()
) -> DatasetEvaluator | OrdinalEvaluator:
    """The evaluator of ``protocol``'s ground truth, for predictions in ``space``: dense depth
    (with ``row_hooks``) or ordinal pairs (which take no row hooks)."""
    if protocol.ground_truth is GroundTruth.ORDINAL:
        if row_hooks:
            raise ValueError(f"protocol {protocol.name} scores ordinal pairs: no row hooks")
        return OrdinalEvaluator(protocol, space)
    return DatasetEvaluator(protocol, space, row_hooks)


def run_on_dataset(
    dataset: Sequence[Sample],
    predictor: Predictor | PredictFn,
    space: PredictionSpace | str,
    protocol: Protocol,
    consumers: Sequence[SampleConsumer],
    *,
    device: str = "cpu",
    batch_size: int = 1,
    progress: bool = True,
    max_samples: int | None = None,
    on_bad: OnBad = "raise",
) -> list[str]:
    """Feed the first ``max_samples`` (default all) samples of ``dataset``, prepared under
    ``protocol``, with their predictions on ``device``, to every consumer (after ``reset``).

    A sample that cannot be read (its files or its prediction file) is left out and named;
    after the whole split, ``on_bad="raise"`` raises :class:`BadSamplesError` naming them all,
    ``"skip"`` returns the list (``"<what>: <reason>"`` per sample).
    """
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    predictor = as_predictor(predictor)
    total = len(dataset) if max_samples is None else min(max_samples, len(dataset))
    for consumer in consumers:
        consumer.reset()
    name = getattr(dataset, "name", protocol.name)  # only a label for the progress bar
    bad: list[str] = []
    with tqdm(total=total, desc=f"eval {name}", unit="img", disable=not progress) as bar:
        for start in range(0, total, batch_size):
            indices = range(start, min(start + batch_size, total))
            samples = [s for s in (_read(dataset, i, protocol, bad) for i in indices) if s]
            for sample, raw in _predict_each(predictor, samples, bad):
                prediction = frame_prediction(raw, space, sample, predictor.frame, device)
                for consumer in consumers:
                    consumer.process(sample, prediction)
            bar.update(len(indices))
    if bad and on_bad == "raise":
        raise BadSamplesError(name, bad, total)
    return bad


def _read(dataset: Sequence[Sample], index: int, protocol: Protocol, bad: list[str]):
    try:
        return prepare_sample(dataset[index], protocol)
    except PathEscapeError:
        raise
    except BAD_SAMPLE_ERRORS as err:
        bad.append(f"sample {index}: {err}")
        return None


def _predict_each(predictor: Predictor, samples: list[Sample], bad: list[str]):
    """``(sample, prediction)`` pairs; a failing batch is retried one sample at a time so that
    each bad one is named."""
    if not samples:
        return []
    try:
        return list(zip(samples, predictor(samples), strict=True))
    except PathEscapeError:
        raise
    except BAD_SAMPLE_ERRORS as err:
        if len(samples) > 1:
            return [pair for s in samples for pair in _predict_each(predictor, [s], bad)]
        bad.append(f"{samples[0]['id']}: {err}")
        return []


def evaluate_predictions(
    dataset: Sequence[Sample],
    predictor: Predictor | PredictFn,
    space: PredictionSpace | str,
    protocol: str | Protocol | None = None,
    *,
    device: str = "cpu",
    batch_size: int = 1,
    progress: bool = True,
    max_samples: int | None = None,
    return_rows: bool = False,
    row_hooks: Sequence[RowHook] = (),
    consumers: Sequence[SampleConsumer] = (),
    on_bad: OnBad = "raise",
) -> dict[str, Any]:
    """Score what ``predictor(samples) -> [prediction in space]`` returns for each
    (border-cropped) sample under ``protocol`` (default: the dataset's).

    ``row_hooks`` add columns to each row (see ``gp2.evaluation.scoring.RowHook``);
    ``consumers`` (e.g. a :class:`PredictionWriter`) also get every scored prediction. The
    summary gets ``"rows"`` too when ``return_rows``. Unreadable samples: see
    :func:`run_on_dataset`; with ``on_bad="skip"`` the summary lists them in ``"bad_samples"``.
    """
    protocol = protocol_for(dataset, protocol)
    evaluator = make_evaluator(protocol, space, row_hooks)
    bad = run_on_dataset(
        dataset,
        predictor,
        space,
        protocol,
        [evaluator, *consumers],
        device=device,
        batch_size=batch_size,
        progress=progress,
        max_samples=max_samples,
        on_bad=on_bad,
    )
    summary = evaluator.evaluate()
    if bad:
        summary["bad_samples"] = bad
    if return_rows:
        summary["rows"] = evaluator.rows
    return summary


def evaluate_model(
    model: torch.nn.Module,
    dataset: Sequence[Sample],
    protocol: str | Protocol | None = None,
    *,
    device: str = "cpu",
    batch_size: int = 1,
    progress: bool = True,
    max_samples: int | None = None,
    short_side: int = 384,
    return_rows: bool = False,
    row_hooks: Sequence[RowHook] = (),
) -> dict[str, Any]:
    """Run ``model`` on ``dataset`` and score it under ``protocol`` (default: the dataset's).

    Returns ``{"scale": {metric: v}, "scale_shift": {metric: v}, "extra": {...},
    "num_samples": n, ...}`` (see :func:`summarize`); the model is put in eval mode for the
    run and its training mode restored afterwards.
    """
    space = model_space(model)
    was_training = model.training
    model.eval()
    try:
        return evaluate_predictions(
            dataset,
            model_predictor(model, device, short_side),
            space,
            protocol,
            device=device,
            batch_size=batch_size,
            progress=progress,
            max_samples=max_samples,
            return_rows=return_rows,
            row_hooks=row_hooks,
        )
    finally:
        model.train(was_training)


def evaluate_dataset(
    opened: EvalDataset,
    source: PredictionSource,
    *,
    device: str = "cpu",
    batch_size: int = 1,
    progress: bool = True,
    max_samples: int | None = None,
    on_bad: OnBad = "raise",
    consumers: Sequence[SampleConsumer] = (),
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The summary and per-sample rows of one opened benchmark split, scored under its protocol
    by the evaluator of its ground truth, from ``source`` (a model or prediction files).

    Beyond :func:`evaluate_predictions`'s keys, the summary has ``num_official`` (the split's
    official size, None where unknown) and, when less than the whole official split is scored
    (a partial download, or ``max_samples``), ``partial``: why. A run that scores no sample
    (none read, or none with more than ``MIN_VALID_PIXELS`` valid pixels) is a ``ValueError``.
    """
    protocol = opened.protocol
    summary = evaluate_predictions(
        opened.dataset,
        source.predictor(protocol.name, device),
        source.output_space,
        protocol,
        device=device,
        batch_size=batch_size,
        progress=progress,
        max_samples=max_samples,
        return_rows=True,
        consumers=consumers,
        on_bad=on_bad,
    )
    rows = summary.pop("rows")
    if summary["num_scored"] == 0:
        total = min(len(opened.dataset), max_samples or len(opened.dataset))
        unreadable = len(summary.get("bad_samples", []))
        raise ValueError(
            f"{protocol.name}: no sample scored ({summary['num_samples']} of {total} read, "
            f"{unreadable} unreadable; an image counts with more than {MIN_VALID_PIXELS} valid "
            "pixels): check the root, the split and the predictions"
        )
    summary["num_official"] = opened.num_official
    partial = opened.partial(max_samples)
    if partial:
        summary["partial"] = partial
    return summary, rows
