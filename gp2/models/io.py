"""gp2 model checkpoints: ``{"model_config": {...}, "model": state_dict, **extra}``.

``load_model(path)`` needs nothing but the file: the config names the preset and its options.
Any checkpoint with those two keys loads, including the trainer's ``last.pt``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch
from torch import nn

from gp2.fileio import atomic_path
from gp2.models.zoo import build_model

# Wrappers whose prefixes can leak into a state dict (DDP, torch.compile).
_WRAPPER_PREFIXES = ("module.", "_orig_mod.")


def unwrap_model(model: nn.Module) -> nn.Module:
    """The plain module under DDP / ``torch.compile`` wrappers."""
    while True:
        if hasattr(model, "_orig_mod"):
            model = model._orig_mod
        elif isinstance(model, nn.parallel.DistributedDataParallel | nn.DataParallel):
            model = model.module
        else:
            return model


def save_model(path: str | os.PathLike, model: nn.Module, **extra: Any) -> Path:
    """Write ``model`` (config + weights) and ``extra`` entries atomically to ``path``.

    Args:
        path: destination file; its folder is created. Written through
            :func:`gp2.fileio.atomic_path`, so a killed job never leaves a truncated checkpoint.
        model: a model from :func:`gp2.models.build_model` (wrappers are unwrapped).
        **extra: more top-level entries (e.g. ``step``); ``model_config``/``model`` are reserved.
    """
    model = unwrap_model(model)
    config = getattr(model, "config", None)
    if not config or "name" not in config:
        raise ValueError(
            "model has no .config naming its preset; build it with gp2.models.build_model"
        )
    reserved = {"model_config", "model"} & set(extra)
    if reserved:
        raise ValueError(f"extra keys {sorted(reserved)} are reserved for the model itself")
    path = Path(path)
    payload = {"model_config": dict(config), "model": model.state_dict(), **extra}
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    return path


def load_model(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> nn.Module:
    """Rebuild and load the model saved at ``path`` (any dict with ``model_config`` + ``model``).

    Returns the model in eval mode. Raises ``FileNotFoundError`` for a missing file and
    ``ValueError`` for a file that is not a gp2 checkpoint or whose weights do not fit the model
    its config names (the missing / unexpected / mis-shaped keys are summarised).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {str(path)!r} does not exist")
    checkpoint = torch.load(path, map_location=map_location, weights_only=True)
    if not isinstance(checkpoint, dict) or not {"model_config", "model"} <= set(checkpoint):
        found = sorted(checkpoint)[:10] if isinstance(checkpoint, dict) else type(checkpoint)
        raise ValueError(
            f"{path} is not a gp2 checkpoint: it needs 'model_config' and 'model' keys, found "
            f"{found}; an official GP² file must go through scripts/convert_official.py first"
        )
    config = dict(checkpoint["model_config"])
    name = config.pop("name")
    model = build_model(name, **config)
    state = _strip_wrapper_prefixes(checkpoint["model"])
    problems = describe_mismatch(model.state_dict(), state)
    if problems:
        raise ValueError(f"checkpoint {path} does not fit model {name!r} {config}: {problems}")
    model.load_state_dict(state)
    return model.eval()


def load_eval_model(
    checkpoint: str | Path | None = None,
    model_name: str | None = None,
    weights: str | Path | None = None,
    device: str = "cpu",
) -> nn.Module:
    """A model in eval mode on ``device`` from a gp2 ``checkpoint``, or ``model_name`` +
    ``weights`` (a gp2 checkpoint or a bare state dict of that model), as scripts/eval.py and
    scripts/visualize.py take them."""
    if checkpoint is not None:
        return load_model(checkpoint).to(device).eval()
    if model_name is None or weights is None:
        raise ValueError("give a checkpoint, or a model name with its weights")
    if not Path(weights).is_file():
        raise FileNotFoundError(f"weights {weights} do not exist")
    model = build_model(model_name)
    loaded = torch.load(weights, map_location="cpu", weights_only=True)
    state = loaded["model"] if isinstance(loaded, dict) and "model" in loaded else loaded
    problems = describe_mismatch(model.state_dict(), state)
    if problems:
        raise ValueError(f"weights {weights} do not fit model {model_name!r}: {problems}")
    model.load_state_dict(state)
    return model.to(device).eval()


def _strip_wrapper_prefixes(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    out = {}
    for key, value in state.items():
        while key.startswith(_WRAPPER_PREFIXES):
            key = key.split(".", 1)[1]
        out[key] = value
    return out


def describe_mismatch(
    expected: dict[str, torch.Tensor], given: dict[str, torch.Tensor], show: int = 5
) -> str:
    """A one-line summary of how ``given`` differs from ``expected`` by key and shape; '' if not."""
    missing = [k for k in expected if k not in given]
    unexpected = [k for k in given if k not in expected]
    shapes = [
        f"{k} {tuple(given[k].shape)} vs {tuple(v.shape)}"
        for k, v in expected.items()
        if k in given and tuple(given[k].shape) != tuple(v.shape)
    ]
    parts = []
    for label, items in (("missing", missing), ("unexpected", unexpected), ("shape", shapes)):
        if items:
            more = f" (+{len(items) - show} more)" if len(items) > show else ""
            parts.append(f"{len(items)} {label}: {', '.join(items[:show])}{more}")
    return "; ".join(parts)
