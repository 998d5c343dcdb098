"""Export a gp2 LRN model to ONNX with dynamic batch, height and width, and check parity.

    python scripts/export_onnx.py OUT.onnx (--checkpoint CKPT | --model NAME) [--opset 17]
        [--check-sizes 384x384 384x512]

Input ``image`` float32 ``[B,3,H,W]`` RGB in [0,1] (H, W multiples of 32; the graph normalises
with the ImageNet mean/std itself); output ``log_depth`` ``[B,1,H,W]``. After export the ONNX
model is run with onnxruntime at each ``--check-sizes`` and compared with PyTorch; a difference
above ``--tolerance`` exits 1. Needs the optional extra: ``pip install -e .[onnx]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from gp2.cli import run
from gp2.models import build_model, load_model
from gp2.models.export import check_parity, export_onnx, parse_size


def _size(text: str) -> tuple[int, int]:
    try:
        return parse_size(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("out", type=Path, help="ONNX file to write")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--checkpoint", type=Path, help="gp2 checkpoint (load_model)")
    source.add_argument("--model", help="preset name, random init (for testing the export)")
    parser.add_argument("--opset", type=int, default=17, help="ONNX opset")
    parser.add_argument("--check-sizes", nargs="*", type=_size, default=[(384, 384), (384, 512)],
                        help="HxW sizes compared with PyTorch")  # fmt: skip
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
    raise SystemExit(run(main))
