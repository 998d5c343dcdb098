"""The official GP² evaluation protocol, for gp2 models and saved predictions of any method."""

from gp2.evaluation import metrics  # noqa: F401  (registers the metrics)
from gp2.evaluation.evaluator import (
    PREDICTION_SPACES,
    evaluate_model,
    evaluate_predictions,
    model_predictor,
    network_input_size,
    score_prediction,
    summarize,
)
from gp2.evaluation.metrics import DEPTH_METRICS, POINT_METRICS
from gp2.evaluation.protocols import PROTOCOLS, Protocol, get_protocol

__all__ = [
    "DEPTH_METRICS",
    "POINT_METRICS",
    "PREDICTION_SPACES",
    "PROTOCOLS",
    "Protocol",
    "evaluate_model",
    "evaluate_predictions",
    "get_protocol",
    "model_predictor",
    "network_input_size",
    "score_prediction",
    "summarize",
]
