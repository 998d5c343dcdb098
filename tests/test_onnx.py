"""ONNX export of the LRN models: dynamic H, W and parity with PyTorch (needs the `onnx` extra)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch

from gp2.models import build_model, save_model
from gp2.models.export import check_parity, export_onnx

# Skipped only without the extra; CI installs it (dev extra) and .ci/run fails if it cannot
# import both, so these tests always run there.
pytest.importorskip("onnx", reason="optional extra: pip install -e .[onnx]")
pytest.importorskip("onnxruntime", reason="optional extra: pip install -e .[onnx]")

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "export_onnx.py"


def trained_like(name: str) -> torch.nn.Module:
    """A model whose BN statistics are not at their init, so BN is really exercised."""
    torch.manual_seed(0)
    model = build_model(name)
    model(torch.rand(2, 3, 64, 64))
    return model.eval()


def test_tiny_export_has_dynamic_size_and_matches_torch(tmp_path):
    model = trained_like("tiny_lrn")
    path = export_onnx(model, tmp_path / "tiny.onnx")
    diffs = check_parity(model, path, [(64, 96), (128, 64), (96, 160)], batch=2)
    assert max(diffs) < 1e-4


def test_cli_from_checkpoint(tmp_path):
    ckpt = save_model(tmp_path / "tiny.pt", trained_like("tiny_lrn"))
    argv = [str(tmp_path / "m.onnx"), "--checkpoint", str(ckpt), "--check-sizes", "64x64", "96x128"]
    done = subprocess.run([sys.executable, str(SCRIPT), *argv], capture_output=True, text=True,
                          timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert "64x64: max |onnxruntime - torch|" in done.stdout and (tmp_path / "m.onnx").is_file()


def test_lite0_export_matches_torch(tmp_path):
    # Small inputs keep it in the default run; the dynamic axes are what a 384x512 call uses.
    model = trained_like("lite0_lrn")
    path = export_onnx(model, tmp_path / "lite0.onnx")
    diffs = check_parity(model, path, [(64, 64), (96, 128)])
    assert max(diffs) < 1e-4
