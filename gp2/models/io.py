"""gp2 model checkpoints: ``{"model_config": {...}, "model": state_dict, **extra}``.

``load_model(path)`` needs nothing but the file: the config names the preset and its options.
Any checkpoint with those two keys loads, including the trainer's ``last.pt``. A checkpoint may
also say what resolution the model was trained at (``"input_size": {"crop_size": [h, w],
"short_side": s}``, the trainer writes it); the loaded model carries it as ``model.input_size``
(an :class:`InputSize`, or ``None``), so that inference feeds the network what it learnt on.
Every file is read through :func:`gp2.fileio.load_torch_file` (tensors only, one-line errors).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from gp2.fileio import atomic_path, load_torch_file
from gp2.models.zoo import build_model

# Wrappers whose prefixes can leak into a state dict (DDP, torch.compile).
_WRAPPER_PREFIXES = ("module.", "_orig_mod.")
INPUT_SIZE_KEY = "input_size"
# The network's shorter side (pixels) for a model whose checkpoint does not say what it was
# trained at: the GP² inference recipe's (docs/design.md §5).
DEFAULT_SHORT_SIDE = 384


@dataclass(frozen=True)
class InputSize:
    """The resolution a model was trained at: its training crop ``(h, w)`` and the shorter side
    (pixels) its validation fed the network; either may be unknown (``None``)."""

    crop_size: tuple[int, int] | None = None
    short_side: int | None = None

    @classmethod
    def from_dict(cls, data: Any) -> InputSize | None:
        """The record of a checkpoint's ``input_size`` entry; ``None`` for a missing or
        malformed one (an old checkpoint: inference falls back to its own default)."""
        if not isinstance(data, dict):
            return None
        crop, short = data.get("crop_size"), data.get("short_side")
        crop_ok = (
            isinstance(crop, list | tuple) and len(crop) == 2 and all(_positive(v) for v in crop)
        )
        record = cls(
            tuple(int(v) for v in crop) if crop_ok else None,
            int(short) if _positive(short) else None,
        )
        return record if record != cls() else None

    @property
    def inference_short_side(self) -> int | None:
        """The shorter side inference should resize to: the validation one, else the crop's."""
        if self.short_side is not None:
            return self.short_side
        return min(self.crop_size) if self.crop_size is not None else None

    def to_dict(self) -> dict[str, Any]:
        return {"crop_size": list(self.crop_size) if self.crop_size else None,
                "short_side": self.short_side}  # fmt: skip


def choose_short_side(model: nn.Module, requested: int | None) -> tuple[int, str]:
    """The network's shorter side (pixels) and why: ``requested`` (``--short-side``), else the
    resolution the checkpoint says the model was trained at (``model.input_size``), else
    :data:`DEFAULT_SHORT_SIDE`."""
    if requested is not None:
        return requested, "--short-side"
    trained = getattr(model, "input_size", None)
    side = trained.inference_short_side if trained is not None else None
    if side is not None:
        return side, "the checkpoint's training resolution"
    return DEFAULT_SHORT_SIDE, "the default: the checkpoint records no training resolution"


def _positive(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value > 0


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
            ``input_size`` (an :class:`InputSize` or its dict) defaults to ``model.input_size``
            when the model carries one.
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
    input_size = extra.pop(INPUT_SIZE_KEY, None) or getattr(model, INPUT_SIZE_KEY, None)
    if isinstance(input_size, InputSize):
        input_size = input_size.to_dict()
    if input_size is not None:
        extra[INPUT_SIZE_KEY] = input_size
    payload = {"model_config": dict(config), "model": model.state_dict(), **extra}
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    return path


def load_model(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> nn.Module:
    """Rebuild and load the model saved at ``path`` (any dict with ``model_config`` + ``model``).

    Returns the model in eval mode, with ``model.input_size`` (:class:`InputSize` or ``None``).
    Raises ``FileNotFoundError`` for a missing file and ``ValueError`` for a file that is not a
    gp2 checkpoint (truncated, foreign, pickled code) or whose weights do not fit the model its
    config names (the missing / unexpected / mis-shaped keys are summarised).
    """
    path = Path(path)
    checkpoint = load_torch_file(path, "checkpoint", map_location)
    if not isinstance(checkpoint, dict) or not {"model_config", "model"} <= set(checkpoint):
        found = (
            sorted(map(str, checkpoint))[:10]
            if isinstance(checkpoint, dict)
            else type(checkpoint).__name__
        )
        raise ValueError(
            f"{path} is not a gp2 checkpoint: it needs 'model_config' and 'model' keys, found "
            f"{found}; an official GP² file must go through scripts/convert_official.py first"
        )
    config = (
        dict(checkpoint["model_config"]) if isinstance(checkpoint["model_config"], dict) else {}
    )
    name = config.pop("name", None)
    if not isinstance(name, str):
        raise ValueError(
            f"checkpoint {path}: its 'model_config' names no model preset; re-save it with "
            f"gp2.models.save_model"
        )
    model = build_model(name, **config)
    state = _strip_wrapper_prefixes(_state_dict_of(checkpoint["model"], path, "checkpoint"))
    problems = describe_mismatch(model.state_dict(), state)
    if problems:
        raise ValueError(f"checkpoint {path} does not fit model {name!r} {config}: {problems}")
    model.load_state_dict(state)
    model.input_size = InputSize.from_dict(checkpoint.get(INPUT_SIZE_KEY))
    return model.eval()


def load_eval_model(
    checkpoint: str | Path | None = None,
    model_name: str | None = None,
    weights: str | Path | None = None,
    device: str = "cpu",
) -> nn.Module:
    """A model in eval mode on ``device`` from a gp2 ``checkpoint``, or ``model_name`` +
    ``weights`` (a gp2 checkpoint or a bare state dict of that model), as scripts/eval.py and
    scripts/visualize.py take them. It carries ``model.input_size`` (:class:`InputSize`, or
    ``None`` where the file does not say)."""
    if checkpoint is not None:
        return load_model(checkpoint).to(device).eval()
    if model_name is None or weights is None:
        raise ValueError("give a checkpoint, or a model name with its weights")
    model = build_model(model_name)
    loaded = load_torch_file(weights, "weights")
    is_checkpoint = isinstance(loaded, dict) and "model" in loaded
    state = _state_dict_of(loaded["model"] if is_checkpoint else loaded, weights, "weights")
    problems = describe_mismatch(model.state_dict(), state)
    if problems:
        raise ValueError(f"weights {weights} do not fit model {model_name!r}: {problems}")
    model.load_state_dict(state)
    model.input_size = InputSize.from_dict(loaded.get(INPUT_SIZE_KEY)) if is_checkpoint else None
    return model.to(device).eval()


def _state_dict_of(state: Any, path: str | Path, what: str) -> dict[str, torch.Tensor]:
    """``state`` when it is a state dict (names -> tensors), else a one-line ``ValueError``."""
    if not isinstance(state, dict) or not all(
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()
    ):
        raise ValueError(
            f"{what} {path} holds no state dict (names -> tensors); give a gp2 checkpoint or "
            f"the state dict of the model"
        )
    return state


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
