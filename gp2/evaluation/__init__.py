"""The official GP² evaluation protocol, for gp2 models and saved predictions of any method.

Roles (docs/design.md §6): ``protocols`` (the benchmark table), ``scoring`` (one prediction ->
one row, with row hooks), ``predictions`` (models and files as predictors, prediction files),
``evaluator`` (the dataset loop and summaries), ``metrics`` / ``planarity`` (pure metrics).
"""

from gp2.data.evalsets import open_eval_dataset
from gp2.evaluation import metrics  # noqa: F401  (registers the metrics)
from gp2.evaluation.evaluator import (
    DatasetEvaluator,
    evaluate_model,
    evaluate_predictions,
    summarize,
)
from gp2.evaluation.metrics import DEPTH_METRICS, POINT_METRICS
from gp2.evaluation.predictions import PredictionWriter, Predictor, file_predictor, model_predictor
from gp2.evaluation.protocols import PROTOCOLS, Protocol, get_protocol
from gp2.evaluation.scoring import (
    ALIGNMENTS,
    PREDICTION_SPACES,
    Frame,
    RowHook,
    ScoredSample,
    planarity_row,
    score_prediction,
)
from gp2.models.inference import network_input_size

__all__ = [
    "ALIGNMENTS",
    "DEPTH_METRICS",
    "POINT_METRICS",
    "PREDICTION_SPACES",
    "PROTOCOLS",
    "DatasetEvaluator",
    "Frame",
    "PredictionWriter",
    "Predictor",
    "Protocol",
    "RowHook",
    "ScoredSample",
    "evaluate_model",
    "evaluate_predictions",
    "file_predictor",
    "get_protocol",
    "model_predictor",
    "network_input_size",
    "open_eval_dataset",
    "planarity_row",
    "score_prediction",
    "summarize",
]
