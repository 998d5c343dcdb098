"""ONNX export of the gp2 depth models with dynamic batch, height and width, and the parity check
against PyTorch (docs/design.md §5, ``scripts/export_onnx.py``; needs the ``onnx`` extra:
``pip install -e .[onnx]``)."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from gp2.fileio import atomic_path
from gp2.models.lrn import input_multiple


def export_onnx(model: nn.Module, path: str | os.PathLike, opset: int = 17) -> Path:
    """Write ``model`` (eval mode, NCHW) to ``path`` as ONNX, atomically: input ``image``
    float32 ``[B,3,H,W]`` RGB in [0,1] (H, W multiples of the model's ``input_multiple``),
    output ``log_depth`` ``[B,1,H,W]``, with dynamic B, H, W; a ViT encoder exports at its one
    traceable size (its ``export_size``), with a dynamic batch only.

    The TorchScript exporter records TF-"same" padding amounts as constants; they are the same
    for every input whose sides are multiples of 32, which the model requires anyway.
    """
    model = model.eval()
    if hasattr(model, "channels_last"):
        model.channels_last = False  # layout hints mean nothing to ONNX
    path = Path(path)
    fixed = getattr(getattr(model, "backbone", None), "export_size", None)
    multiple = input_multiple(model)
    example = torch.rand(1, 3, *(fixed or (2 * multiple, 3 * multiple)))
    axes = {0: "batch"} if fixed else {0: "batch", 2: "height", 3: "width"}
    with atomic_path(path) as tmp, warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # tracer warnings about size-derived Python ints
        torch.onnx.export(
            model, (example,), str(tmp), dynamo=False, opset_version=opset,
            input_names=["image"], output_names=["log_depth"],
            dynamic_axes={"image": axes, "log_depth": axes},
        )  # fmt: skip
    return path


def check_parity(
    model: nn.Module, path: str | os.PathLike, sizes: list[tuple[int, int]], batch: int = 1
) -> list[float]:
    """Largest |onnxruntime - PyTorch| log-depth difference at each ``(H, W)`` in ``sizes``."""
    import onnxruntime

    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    diffs = []
    for height, width in sizes:
        image = torch.rand(batch, 3, height, width)
        with torch.no_grad():
            expected = model(image).numpy()
        (got,) = session.run(None, {"image": image.numpy()})
        if got.shape != expected.shape:
            raise AssertionError(f"ONNX output {got.shape} != PyTorch {expected.shape}")
        diffs.append(float(np.abs(got - expected).max()))
    return diffs


def parse_size(text: str) -> tuple[int, int]:
    """``"HxW"`` -> ``(H, W)``, both positive multiples of 32 (``ValueError`` otherwise)."""
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise ValueError(f"size {text[:40]!r} must be HxW, e.g. 384x512")
    height, width = (int(p) for p in parts)
    if height <= 0 or width <= 0 or height % 32 or width % 32:
        raise ValueError(f"size {text[:40]!r}: both sides must be positive multiples of 32")
    return height, width
