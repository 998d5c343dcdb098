"""Every command line that reads a torch file, run as a user types it, on a file that is not a
checkpoint: one ``error:`` line naming the file, the bad-input exit code, no traceback and never
torch's advice to turn ``weights_only`` off (which would run the file's pickled code)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from gp2.cli import EXIT_CODES
from gp2.data.io import write_image_rgb
from gp2.evaluation.report import results_table
from gp2.experiments.pcm_report import run_record
from gp2.models import build_model, load_model, save_model
from gp2.models.convert import convert_checkpoint
from gp2.models.io import load_eval_model
from gp2.models.pcm import load_pcm

REPO = Path(__file__).resolve().parents[1]
BAD_INPUT = next(code for cls, code, _ in EXIT_CODES if cls is ValueError)
# (script, argv): each reaches its torch-file read before any long work; {bad} is the file.
ENTRY_POINTS = {
    "eval": ("eval", "--datasets synthetic --checkpoint {bad} --out o"),
    "predict": ("predict", "--checkpoint {bad} --input img.png --out o"),
    "visualize": ("visualize", "--dataset synthetic --checkpoint {bad} --out o"),
    "convert_official": ("convert_official", "{bad} o.pt --from gp2 --model lite0_lrn"),
    "export_onnx": ("export_onnx", "o.onnx --checkpoint {bad}"),
    "eval_pcm": ("eval_pcm", "--run a={bad} --split val --num 1 --size 32 32 --out o.json"),
}
# visualize --pcm-checkpoint and predict --focal auto read theirs with load_pcm, as eval_pcm does.


def write_bad_file(folder: Path, kind: str) -> Path:
    """A file torch cannot read as a checkpoint with ``weights_only=True``."""
    path = folder / f"{kind}.pt"
    if kind == "truncated":
        whole = folder / "whole.pt"
        save_model(whole, build_model("tiny_lrn"))
        data = whole.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif kind == "not_torch":
        path.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4)
    else:  # pickled code: an object only full unpickling would rebuild
        torch.save({"model": argparse.Namespace(x=1)}, path, _use_new_zipfile_serialization=False)
    return path


def run_script(commands, name: str, argv: list[str], cwd: Path):
    """``python scripts/<name>.py ARGV`` in ``cwd``, as typed (the session's command runner)."""
    return commands.run([f"scripts/{name}.py", *argv], cwd=cwd)


CASES = [(entry, kind) for entry in ENTRY_POINTS for kind in ("truncated", "not_torch")]
CASES.append(("predict", "pickled_code"))


def test_a_bad_torch_file_is_one_error_line_naming_it(tmp_path, commands):
    image = np.random.default_rng(0).integers(0, 255, (40, 56, 3), dtype=np.uint8)
    write_image_rgb(tmp_path / "img.png", image)
    bad = {kind: write_bad_file(tmp_path, kind) for kind in {kind for _, kind in CASES}}

    done = {}
    for entry, kind in CASES:
        script, argv = ENTRY_POINTS[entry]
        done[entry, kind] = run_script(
            commands, script, argv.format(bad=bad[kind]).split(), tmp_path
        )
    for (entry, kind), result in done.items():
        lines = [line for line in result.stderr.splitlines() if line.strip()]
        where = f"{entry} on a {kind} file: {result.stderr[-1500:]}"
        assert result.returncode == BAD_INPUT, where
        assert len(lines) == 1 and lines[0].startswith("error: "), where
        assert str(bad[kind]) in lines[0] and "Traceback" not in result.stderr, where
        assert "weights_only=False" not in result.stdout + result.stderr, where
    assert not (tmp_path / "o").exists()  # nothing was written before the file was read


def test_compare_refuses_a_file_that_is_not_an_eval_summary_in_one_line(tmp_path, commands):
    (tmp_path / "binary.json").write_bytes(bytes(range(128, 256)))
    (tmp_path / "index.json").write_text(json.dumps({"format": "gp2-predictions-2", "images": {}}))
    done = [
        run_script(commands, "compare", [name], tmp_path) for name in ("binary.json", "index.json")
    ]
    for name, result in zip(["binary.json", "index.json"], done):
        lines = [line for line in result.stderr.splitlines() if line.strip()]
        assert result.returncode == BAD_INPUT and len(lines) == 1, result.stderr[-1500:]
        assert lines[0].startswith(f"error: {name} is not ") and "summary.json" in lines[0]


def test_compare_sorts_the_ranked_table_best_first():
    def summary(delta: float) -> dict:
        return {"tum": {"scale": {"delta1_err": delta}, "default_alignment": "scale"}}

    table = results_table({"worst": summary(0.3), "best": summary(0.1), "mid": summary(0.2)})
    rows = [line.split(" | ")[0].strip("| ") for line in table.splitlines()[2:]]
    assert rows == ["best", "mid", "worst"]


LOADERS = {
    "load_model": lambda path: load_model(path),
    "load_eval_model weights": lambda path: load_eval_model(None, "tiny_lrn", path),
    "load_pcm": lambda path: load_pcm(path),
    "convert_checkpoint": lambda path: convert_checkpoint(
        path, path.with_suffix(".out"), "gp2", "lite0_lrn"
    ),  # fmt: skip
    "eval_pcm run_record": lambda path: run_record(path),
}


@pytest.mark.parametrize("kind", ["truncated", "not_torch", "pickled_code", "a_tensor"])
@pytest.mark.parametrize("loader", sorted(LOADERS))
def test_every_loader_names_a_bad_file_in_one_line(tmp_path, loader, kind):
    if kind == "a_tensor":  # a torch file, but no state dict
        path = tmp_path / "tensor.pt"
        torch.save(torch.zeros(3), path)
    else:
        path = write_bad_file(tmp_path, kind)
    try:
        LOADERS[loader](path)
    except ValueError as err:
        message = str(err)
    else:
        assert kind == "a_tensor" and loader == "eval_pcm run_record"  # it reads no weights
        return
    assert str(path) in message and "\n" not in message and "weights_only=False" not in message
