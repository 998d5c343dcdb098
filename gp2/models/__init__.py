"""Depth models (docs/design.md §5): GP² LRN presets, checkpoints, inference.

Importing this package registers every preset: it imports each module in ``gp2/models/``, so a
new model family only needs a module with ``@MODELS.register("name")`` presets.
"""

import importlib
import pkgutil

from gp2.models.inference import network_input_size, predict
from gp2.models.io import describe_mismatch, load_model, save_model, unwrap_model
from gp2.models.lrn import CRPBlock, DepthModel, LRNDecoder
from gp2.models.zoo import NOT_IMAGE_MODELS, build_model, depth_model_names, model_names

for _module in pkgutil.iter_modules(__path__):
    importlib.import_module(f"{__name__}.{_module.name}")

__all__ = [
    "NOT_IMAGE_MODELS",
    "CRPBlock",
    "DepthModel",
    "LRNDecoder",
    "build_model",
    "depth_model_names",
    "describe_mismatch",
    "load_model",
    "model_names",
    "network_input_size",
    "predict",
    "save_model",
    "unwrap_model",
]
