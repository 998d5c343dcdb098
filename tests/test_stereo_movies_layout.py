"""prepare_stereo_movies.py on a film whose views are not where ``--layout`` says: it keeps no
frame, so it exits nonzero with one line naming the options to try, and writes no manifest."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from gp2.data.synthetic import render_scene, render_stereo

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "prepare_stereo_movies.py"
H, W, SECONDS = 64, 96, 4
OPTIONS = ["--every-s", "1", "--skip", "0", "--num-disparities", "32", "--min-disparity", "-8"]


def _uint8(image: np.ndarray) -> np.ndarray:
    return (np.clip(image, 0, 1) * 255 + 0.5).astype(np.uint8)


def _write_film(path: Path, layout: str) -> None:
    """1 fps: ``tb`` stacks rendered left and right views (seeds 0, 1, 3: the filter keeps
    them); ``2d`` is one rendered picture per frame, as wide as a side-by-side frame."""
    size = (W, 2 * H) if layout == "tb" else (2 * W, H)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 1, size)
    assert writer.isOpened()
    for second in range(SECONDS):
        if layout == "tb":
            scene = render_stereo((0, 1, 3, 0)[second], H, W)
            frame = np.concatenate([_uint8(scene["image"]), _uint8(scene["right"])], axis=0)
        else:
            frame = _uint8(render_scene(second, H, 2 * W)["image"])
        writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    writer.release()


def _prepare(video: Path, out: Path, *extra: str) -> subprocess.CompletedProcess:
    command = [sys.executable, str(SCRIPT), str(video), "--out", str(out), *OPTIONS, *extra]
    return subprocess.run(command, capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("film", ["2d", "tb"])
def test_a_film_with_no_frame_kept_is_an_error_naming_the_layout_options(tmp_path, film):
    video = tmp_path / f"{film}_film.avi"
    _write_film(video, film)
    done = _prepare(video, tmp_path / "out")
    assert done.returncode == 10, done.stdout + done.stderr
    errors = [line for line in done.stderr.splitlines() if "error" in line]  # the bar aside
    assert len(errors) == 1 and errors[0].startswith("error: "), done.stderr
    line = errors[0]
    assert video.name in line and f"no frame of {SECONDS} kept" in line
    assert "--layout tb" in line and "--squeezed" in line and "2D" in line
    summary = json.loads((tmp_path / "out" / "train" / "summary.json").read_text())
    assert summary["kept"] == 0 and summary["sampled"] == SECONDS and summary["manifest"] is None
    assert not (tmp_path / "out" / "data_manifests").exists()  # no empty dataset to train on


def test_the_layout_the_error_names_reads_the_film(tmp_path):
    video = tmp_path / "tb_film.avi"
    _write_film(video, "tb")
    done = _prepare(video, tmp_path / "out", "--layout", "tb")
    assert done.returncode == 0, done.stderr
    summary = json.loads((tmp_path / "out" / "train" / "summary.json").read_text())
    assert summary["kept"] == SECONDS and Path(summary["manifest"]).is_file()
