"""The official GP² evaluation protocol, for gp2 models and saved predictions of any method.

Roles (docs/design.md §6): ``protocols`` (the benchmark table), ``datasets`` (a benchmark split,
found and checked to be complete), ``scoring`` (one prediction -> one row, with row hooks),
``predictions`` (models and files as predictors, prediction files), ``evaluator`` (the dataset
loop, the evaluators and summaries), ``runner`` (one run into an OUT folder, scripts/eval.py),
``metrics`` / ``planarity`` (pure metrics).
"""

from gp2.evaluation import metrics  # noqa: F401  (registers the metrics)
from gp2.evaluation.datasets import EvalDataset, open_eval_dataset, resolve_eval_root
from gp2.evaluation.evaluator import (
    DatasetEvaluator,
    OrdinalEvaluator,
    evaluate_dataset,
    evaluate_model,
    evaluate_predictions,
    make_evaluator,
    summarize,
)
from gp2.evaluation.metrics import DEPTH_METRICS, POINT_METRICS
from gp2.evaluation.predictions import (
    PredictionSource,
    PredictionWriter,
    Predictor,
    file_predictor,
    model_predictor,
)
from gp2.evaluation.protocols import PROTOCOLS, Protocol, get_protocol
from gp2.evaluation.runner import EvalRun, eval_provenance, run_evaluation
from gp2.evaluation.scoring import (
    ALIGNMENTS,
    PREDICTION_SPACES,
    Frame,
    RowHook,
    ScoredSample,
    planarity_row,
    score_prediction,
)

__all__ = [
    "ALIGNMENTS",
    "DEPTH_METRICS",
    "POINT_METRICS",
    "PREDICTION_SPACES",
    "PROTOCOLS",
    "DatasetEvaluator",
    "EvalDataset",
    "EvalRun",
    "Frame",
    "OrdinalEvaluator",
    "PredictionSource",
    "PredictionWriter",
    "Predictor",
    "Protocol",
    "RowHook",
    "ScoredSample",
    "eval_provenance",
    "evaluate_dataset",
    "evaluate_model",
    "evaluate_predictions",
    "file_predictor",
    "get_protocol",
    "make_evaluator",
    "model_predictor",
    "open_eval_dataset",
    "planarity_row",
    "resolve_eval_root",
    "run_evaluation",
    "score_prediction",
    "summarize",
]
