"""Export a gp2 LRN model to ONNX with dynamic batch, height and width, and check parity.

    python scripts/export_onnx.py OUT.onnx (--checkpoint CKPT | --model NAME) [--opset 17]
        [--check-sizes 384x384 384x512]

Input ``image`` float32 ``[B,3,H,W]`` RGB in [0,1] (H, W multiples of 32; the graph normalises
with the ImageNet mean/std itself); output ``log_depth`` ``[B,1,H,W]``. After export the ONNX
model is run with onnxruntime at each ``--check-sizes`` and compared with PyTorch.
Needs the optional extra: ``pip install -e .[onnx]``.
"""

from __future__ import annotations

import argparse
import os
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from gp2.models import build_model, load_model

DYNAMIC_AXES = {
    "image": {0: "batch", 2: "height", 3: "width"},
    "log_depth": {0: "batch", 2: "height", 3: "width"},
}


def export_onnx(model: nn.Module, path: str | os.PathLike, opset: int = 17) -> Path:
    """Write ``model`` (eval mode, NCHW) to ``path`` as ONNX with dynamic B, H, W.

    The TorchScript exporter records TF-"same" padding amounts as constants; they are the same
    for every input whose sides are multiples of 32, which the model requires anyway.
    """
    model = model.eval()
    if hasattr(model, "channels_last"):
        model.channels_last = False  # layout hints mean nothing to ONNX
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    example = torch.rand(1, 3, 64, 96)
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # tracer warnings about size-derived Python ints
        torch.onnx.export(
            model, (example,), str(path), dynamo=False, opset_version=opset,
            input_names=["image"], output_names=["log_depth"], dynamic_axes=DYNAMIC_AXES,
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


def _size(text: str) -> tuple[int, int]:
    height, width = (int(v) for v in text.lower().split("x"))
    return height, width


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="ONNX file to write")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--checkpoint", type=Path, help="gp2 checkpoint (load_model)")
    source.add_argument("--model", help="preset name, random init (for testing the export)")
    parser.add_argument("--opset", type=int, default=17)
    parser.add_argument("--check-sizes", nargs="*", type=_size, default=[(384, 384), (384, 512)])
    parser.add_argument("--tolerance", type=float, default=1e-3, help="max |diff| in log-depth")
    args = parser.parse_args(argv)
    model = load_model(args.checkpoint) if args.checkpoint else build_model(args.model).eval()
    path = export_onnx(model, args.out, args.opset)
    print(f"wrote {path}")
    if args.check_sizes:
        diffs = check_parity(model, path, args.check_sizes)
        for (height, width), diff in zip(args.check_sizes, diffs):
            print(f"  {height}x{width}: max |onnxruntime - torch| = {diff:.2e}")
        if max(diffs) > args.tolerance:
            print(f"parity FAILED (tolerance {args.tolerance})")
            return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
