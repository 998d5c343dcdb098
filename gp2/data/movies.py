"""3D video -> the ``stereo_movies`` dataset (layout: ``gp2/data/adapters/stereo_movies.py``).

The library half of ``scripts/prepare_stereo_movies.py`` (docs/design.md §4): reading the sampled
frames of side-by-side or top-bottom video, and the per-frame work (split the views, two-way SGBM
with a left-right check, the paper's filter, the files of a kept frame, each written atomically)
as a shardable job (``gp2.data.shards``), so that worker processes and other machines run it.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from gp2.data.adapters.stereo_movies import StereoMovies
from gp2.data.io import write_pfm
from gp2.data.manifest import write_manifest
from gp2.data.shards import ItemResult, ShardJob, kept_rows, note_counts
from gp2.data.stereo import (
    default_num_disparities,
    disparity_from_stereo,
    fit_width,
    keep_image,
    split_views,
)
from gp2.errors import VideoReadError
from gp2.fileio import atomic_path, write_bytes_atomic, write_text_atomic

FRAME_OPTIONS = (
    "split",
    "layout",
    "squeezed",
    "every_s",
    "skip",
    "max_width",
    "num_disparities",
    "min_disparity",
    "lr_threshold",
    "min_valid",
    "min_range",
)
"""What a frame's outputs depend on (the script's options of the same names)."""


def frame_row(split: str, video: str, index: int) -> dict[str, str]:
    """The manifest row (paths relative to the root) of frame ``index`` of ``video``."""
    base = f"{split}/{video}"
    return {
        "image": f"{base}/image/{index:06d}.png",
        "disparity": f"{base}/disparity/{index:06d}.pfm",
        "mask": f"{base}/mask/{index:06d}.png",
    }


def _write_png(path: Path, image: np.ndarray) -> None:
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise OSError(f"could not encode {path}")
    write_bytes_atomic(path, data.tobytes())


def write_frame(
    root: Path, row: dict[str, str], left_rgb: np.ndarray, disparity: np.ndarray, valid: np.ndarray
) -> None:
    """Write one kept frame's three files, each atomically (``gp2.fileio``), so that a killed
    job leaves whole files or none."""
    _write_png(Path(root) / row["image"], cv2.cvtColor(left_rgb, cv2.COLOR_RGB2BGR))
    with atomic_path(Path(root) / row["disparity"]) as tmp:
        write_pfm(tmp, disparity)
    _write_png(Path(root) / row["mask"], valid.astype(np.uint8) * 255)


@dataclass(frozen=True)
class MovieFrame:
    """One sampled frame of a 3D video (BGR, packed views) and what to make of it: ``options``
    holds ``split``, ``layout``, ``squeezed``, ``max_width``, ``num_disparities``,
    ``min_disparity``, ``lr_threshold``, ``min_valid`` and ``min_range``."""

    frame: np.ndarray
    video: str
    index: int
    root: Path
    options: dict[str, Any]


def prepare_frame(task: MovieFrame) -> ItemResult:
    """Split, match both ways, filter, and write a kept frame; the row, or None and why not."""
    o = task.options
    left, right = split_views(task.frame, o["layout"], o["squeezed"])
    left, right = fit_width(left, o["max_width"]), fit_width(right, o["max_width"])
    num = o["num_disparities"] or default_num_disparities(left.shape[1])
    min_disparity = -(num // 2) if o["min_disparity"] is None else o["min_disparity"]
    disparity, valid = disparity_from_stereo(
        left, right, min_disparity=min_disparity, num_disparities=num,
        lr_threshold_px=o["lr_threshold"],
    )  # fmt: skip
    keep, reason = keep_image(disparity, valid, o["min_valid"], o["min_range"])
    if not keep:
        return ItemResult(None, f"rejected: {reason.split(' (')[0]}")
    row = frame_row(o["split"], task.video, task.index)
    write_frame(task.root, row, left, disparity, valid)
    return ItemResult(row, "kept")


def open_video(path: Path) -> tuple[cv2.VideoCapture, float, int]:
    """An opened capture, its frame rate and frame count; ``VideoReadError`` naming the file."""
    if not path.is_file():
        raise VideoReadError(f"{path}: video file does not exist")
    capture = cv2.VideoCapture(str(path))
    fps = capture.get(cv2.CAP_PROP_FPS) if capture.isOpened() else 0.0
    count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) if capture.isOpened() else 0
    if not capture.isOpened() or fps <= 0 or count <= 0:
        capture.release()
        raise VideoReadError(f"{path}: cannot be opened as a video (corrupt, or an unknown codec?)")
    return capture, fps, count


def sample_frame_indices(fps: float, count: int, every_s: float, skip: float) -> list[int]:
    """Frame indices one per ``every_s`` seconds inside ``[skip, 1 - skip]`` of the video."""
    duration = count / fps
    start, stop = skip * duration, (1.0 - skip) * duration
    times = np.arange(start, stop, every_s)
    return sorted({min(count - 1, int(round(t * fps))) for t in times})


def read_frames(path: Path, wanted: list[int]) -> Iterator[tuple[int, np.ndarray]]:
    """``(index, BGR frame)`` for the wanted indices, read sequentially (seeking is unreliable
    across codecs)."""
    capture, _, _ = open_video(path)
    wanted_set, last = set(wanted), max(wanted, default=-1)
    try:
        for index in range(last + 1):
            if not capture.grab():
                raise VideoReadError(f"{path}: decoding stopped at frame {index} of {last + 1}")
            if index in wanted_set:
                ok, frame = capture.retrieve()
                if not ok:
                    raise VideoReadError(f"{path}: frame {index} cannot be decoded")
                yield index, frame
    finally:
        capture.release()


def video_name(path: Path) -> str:
    """The folder of a video's frames: its file name without suffix, spaces made '_'."""
    return path.stem.replace(" ", "_")


def movie_job(
    videos: list[Path], out: Path, options: dict[str, Any]
) -> tuple[ShardJob, Callable[[list[int]], Iterator[tuple[int, MovieFrame]]]]:
    """The job of the sampled frames of ``videos`` (items ``<video>/<frame:06d>``, by video name
    then frame) with ``options`` (the keys of :data:`FRAME_OPTIONS`), and its ``tasks``: the
    decoded frames of the given positions, each video read once from its start."""
    by_name: dict[str, Path] = {}
    for path in videos:
        if by_name.setdefault(video_name(path), path) != path:
            raise ValueError(
                f"{path} and {by_name[video_name(path)]} would share the folder "
                f"{video_name(path)}: rename one"
            )
    frames: list[tuple[str, int]] = []
    for name in sorted(by_name):
        capture, fps, count = open_video(by_name[name])
        capture.release()
        wanted = sample_frame_indices(fps, count, options["every_s"], options["skip"])
        frames += [(name, index) for index in wanted]
    items = tuple(f"{name}/{index:06d}" for name, index in frames)
    split = options["split"]
    job = ShardJob(out / split / ".shards", items, options, name=f"stereo_movies/{split}")

    def tasks(positions: list[int]) -> Iterator[tuple[int, MovieFrame]]:
        for name in sorted({frames[at][0] for at in positions}):
            at_of = {frames[at][1]: at for at in positions if frames[at][0] == name}
            for index, frame in read_frames(by_name[name], sorted(at_of)):
                yield at_of[index], MovieFrame(frame, name, index, out, options)

    return job, tasks


def write_outputs(
    videos: list[Path], out: Path, split: str, results: list[ItemResult]
) -> dict[str, Any]:
    """``summary.json`` of the merged results and, when a frame was kept, the manifest (its
    path in the summary, else None); returns the summary."""
    manifest = out / "data_manifests" / "stereo_movies" / f"{split}.txt"
    rows = kept_rows(results)
    if rows:
        write_manifest(manifest, "stereo_movies", split, StereoMovies.columns, rows)
    notes = note_counts(results)
    summary = {
        "videos": [str(v) for v in videos],
        "sampled": len(results),
        "kept": notes.pop("kept", 0),
        "rejected": notes,
        "manifest": str(manifest) if rows else None,
    }
    write_text_atomic(out / split / "summary.json", json.dumps(summary, indent=1) + "\n")
    return summary


LAYOUT_HALVES = {"sbs": "left | right", "tb": "top / bottom"}
OTHER_LAYOUT = {"sbs": "tb (top-bottom)", "tb": "sbs (side-by-side)"}


def refuse_empty(summary: dict[str, Any], layout: str, squeezed: bool) -> None:
    """A run that kept no frame is a ``ValueError`` whose one line says why: when every sampled
    frame failed the stereo filter, the film's views are not where ``layout`` (and ``squeezed``)
    put them, or it is a 2D film, and the line names the options to try."""
    if summary["kept"]:
        return
    videos = [Path(v).name for v in summary["videos"]]
    films = ", ".join(videos[:3]) + (f" and {len(videos) - 3} more" if len(videos) > 3 else "")
    if not summary["sampled"]:
        raise ValueError(f"{films}: no frame sampled; lower --every-s or --skip")
    reasons = ", ".join(
        f"{n} {note.removeprefix('rejected: ')}" for note, n in summary["rejected"].items()
    )
    squeeze = "without --squeezed" if squeezed else "--squeezed (half-size views)"
    raise ValueError(
        f"{films}: no frame of {summary['sampled']} kept ({reasons}): the views do not match "
        f"as {LAYOUT_HALVES[layout]}{' squeezed' if squeezed else ''} halves; try --layout "
        f"{OTHER_LAYOUT[layout]} or {squeeze}, or the film is 2D (no stereo to learn from)"
    )
