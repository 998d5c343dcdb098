"""prepare_stereo_movies.py end to end on a small side-by-side video, and its adapter."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from gp2.data import build_dataset, movies_cli
from gp2.data.movies import open_video
from gp2.data.stereo import bad_pixel_rate, split_views
from gp2.data.synthetic import render_stereo

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "prepare_stereo_movies.py"
H, W, FPS = 96, 128, 2
SCENE_OF_SECOND = {0: 0, 1: 0, 2: 1, 4: 2, 6: 3, 7: 4, 8: 9, 9: 9}  # scenes that pass the filter


def _script():
    return {"main": movies_cli.main, "open_video": open_video, "split_views": split_views}


def _pair(seed: int):
    s = render_stereo(seed, H, W)
    to8 = [(np.clip(v, 0, 1) * 255 + 0.5).astype(np.uint8) for v in (s["image"], s["right"])]
    return to8, s


def _write_sbs_video(path: Path):
    """10 s at 2 fps: second 3 is a uniform frame (no valid disparity), second 5 has unrelated
    views (too few valid pixels), the others show rendered scenes; returns truths per frame."""
    rng = np.random.default_rng(0)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (2 * W, H))
    assert writer.isOpened()
    truths = {}
    for second in range(10):
        if second == 3:
            left = right = np.full((H, W, 3), 128, np.uint8)
        elif second == 5:
            left, right = (rng.integers(0, 256, (H, W, 3)).astype(np.uint8) for _ in range(2))
        else:
            (left, right), scene = _pair(SCENE_OF_SECOND[second])
            truths[second] = scene
        frame = cv2.cvtColor(np.concatenate([left, right], axis=1), cv2.COLOR_RGB2BGR)
        for _ in range(FPS):
            writer.write(frame)
    writer.release()
    return truths


def test_prepare_sbs_video_writes_a_filtered_utss_dataset(tmp_path, capsys):
    video = tmp_path / "film.avi"
    truths = _write_sbs_video(video)
    out = tmp_path / "movies"
    options = ["--min-disparity", "-8", "--num-disparities", "48"]
    assert _script()["main"]([str(video), "--out", str(out), *options]) == 0
    summary = json.loads((out / "train" / "summary.json").read_text())
    # 1 frame/s in [1 s, 9 s): seconds 1..8; the uniform and the unrelated frame are rejected.
    assert summary["sampled"] == 8
    assert summary["rejected"]["rejected: no valid disparity"] == 1
    assert summary["rejected"]["rejected: too few valid pixels"] == 1
    assert summary["kept"] + sum(summary["rejected"].values()) == 8 and summary["kept"] == 6
    assert "8 frames sampled" in capsys.readouterr().out
    written = sorted(p.stem for p in (out / "train" / "film" / "image").glob("*.png"))
    assert "000006" not in written and "000010" not in written  # seconds 3 and 5
    ds = build_dataset("stereo_movies", out, "train")
    assert len(ds) == summary["kept"]
    rates = []
    for i in range(len(ds)):
        s = ds[i]
        assert s["supervision"] == "utss" and s["target_kind"] == "disparity"
        assert s["image"].shape == (3, H, W) and s["mask"].float().mean() > 0.8
        second = int(s["id"].rsplit("__", 1)[1]) // FPS
        truth = truths[second]
        mask = s["mask"][0].numpy() & truth["mask"]
        rates.append(bad_pixel_rate(s["target"][0].numpy(), mask, truth["disparity"]))
    # After MJPG compression; measured: 3.1 % on average, 6.6 % on the worst frame.
    assert np.mean(rates) < 0.04 and max(rates) < 0.08, rates
    assert [r["image"] for r in ds.scan(out, "train")] == [r["image"] for r in ds.rows]


def test_unreadable_video_is_an_error_naming_the_file(tmp_path, capsys):
    bad = tmp_path / "broken.avi"
    bad.write_bytes(b"not a video at all" * 100)
    assert _script()["main"]([str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "broken.avi" in err
    with pytest.raises(OSError, match="missing.avi"):
        _script()["open_video"](tmp_path / "missing.avi")


def test_split_views_layouts():
    split_views = _script()["split_views"]
    frame = np.zeros((20, 40, 3), np.uint8)
    frame[:, 20:] = 255
    left, right = split_views(frame, "sbs", squeezed=False)
    assert left.shape == right.shape == (20, 20, 3) and left.max() == 0 and right.min() == 255
    left, right = split_views(frame, "sbs", squeezed=True)
    assert left.shape == (20, 40, 3)
    left, right = split_views(frame.transpose(1, 0, 2), "tb", squeezed=True)
    assert left.shape == (40, 20, 3) and left.max() == 0 and right.min() == 255
