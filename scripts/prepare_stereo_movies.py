"""Turn side-by-side or top-bottom 3D video into the UTSS ``stereo_movies`` dataset.

    python scripts/prepare_stereo_movies.py film1.mkv film2.mp4 --out data/stereo_movies \\
        [--layout sbs|tb] [--squeezed] [--split train] [--every-s 1] [--skip 0.1] \\
        [--max-width 960] [--num-disparities 64] [--min-disparity -32] [--lr-threshold 1]

Per video: one frame per second (``--every-s``), skipping the first and last 10 % (``--skip``:
opening and closing credits); split into left and right views (``--squeezed``: half-SBS/TB, each
view stretched back to the full frame aspect); left-view disparity from two-way SGBM with a
left-right check (``gp2.data.stereo``); the paper's filter (> 80 % valid pixels, range > 8 px).
Kept frames are written in the layout of ``gp2/data/adapters/stereo_movies.py`` with the manifest
``<out>/data_manifests/stereo_movies/<split>.txt``; rejected frames are counted by reason, never
written. A summary is printed and saved as ``<out>/<split>/summary.json``.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from gp2.data.adapters.stereo_movies import StereoMovies
from gp2.data.io import write_image_rgb, write_pfm
from gp2.data.manifest import write_manifest
from gp2.data.stereo import default_num_disparities, disparity_from_stereo, keep_image
from gp2.fileio import write_text_atomic

LAYOUTS = ("sbs", "tb")


class VideoReadError(OSError):
    """A video cannot be opened or decoded; the message names the file."""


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


def split_views(frame: np.ndarray, layout: str, squeezed: bool) -> tuple[np.ndarray, np.ndarray]:
    """Left and right RGB views of a packed stereo frame (``sbs``: left half is the left view;
    ``tb``: top half); ``squeezed`` stretches each half back to the full frame's size."""
    rgb = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
    h, w = rgb.shape[:2]
    if layout == "sbs":
        left, right = rgb[:, : w // 2], rgb[:, w // 2 : 2 * (w // 2)]
        size = (2 * (w // 2), h)
    else:
        left, right = rgb[: h // 2], rgb[h // 2 : 2 * (h // 2)]
        size = (w, 2 * (h // 2))
    if squeezed:
        left, right = (cv2.resize(v, size, interpolation=cv2.INTER_LINEAR) for v in (left, right))
    return np.ascontiguousarray(left), np.ascontiguousarray(right)


def _fit_width(view: np.ndarray, max_width: int | None) -> np.ndarray:
    if max_width is None or view.shape[1] <= max_width:
        return view
    height = int(round(view.shape[0] * max_width / view.shape[1]))
    return cv2.resize(view, (max_width, height), interpolation=cv2.INTER_AREA)


def write_frame(out: Path, split: str, video: str, index: int, left, disparity, valid) -> dict:
    """Write one kept frame; returns its manifest row (paths relative to ``out``)."""
    base = f"{split}/{video}"
    row = {
        "image": f"{base}/image/{index:06d}.png",
        "disparity": f"{base}/disparity/{index:06d}.pfm",
        "mask": f"{base}/mask/{index:06d}.png",
    }
    write_image_rgb(out / row["image"], left)
    write_pfm(out / row["disparity"], disparity)
    if not cv2.imwrite(str(out / row["mask"]), valid.astype(np.uint8) * 255):
        raise OSError(f"could not write {out / row['mask']}")
    return row


def prepare_video(path: Path, out: Path, args: argparse.Namespace, counts: Counter) -> list[dict]:
    """Sample, match, filter and write the frames of one video; counts go into ``counts``."""
    capture, fps, count = open_video(path)
    capture.release()
    wanted = sample_frame_indices(fps, count, args.every_s, args.skip)
    video = path.stem.replace(" ", "_")
    (out / args.split / video / "mask").mkdir(parents=True, exist_ok=True)
    rows = []
    for index, frame in tqdm(read_frames(path, wanted), total=len(wanted), desc=video):
        left, right = split_views(frame, args.layout, args.squeezed)
        left, right = _fit_width(left, args.max_width), _fit_width(right, args.max_width)
        num = args.num_disparities or default_num_disparities(left.shape[1])
        min_disparity = -(num // 2) if args.min_disparity is None else args.min_disparity
        disparity, valid = disparity_from_stereo(
            left, right, min_disparity=min_disparity, num_disparities=num,
            lr_threshold_px=args.lr_threshold,
        )  # fmt: skip
        keep, reason = keep_image(disparity, valid, args.min_valid, args.min_range)
        counts["sampled"] += 1
        if not keep:
            counts[f"rejected: {reason.split(' (')[0]}"] += 1
            continue
        counts["kept"] += 1
        rows.append(write_frame(out, args.split, video, index, left, disparity, valid))
    return rows


def prepare(videos: list[Path], out: Path, args: argparse.Namespace) -> dict:
    """Process every video, write the manifest and the summary; returns the summary."""
    counts: Counter = Counter()
    rows: list[dict] = []
    for path in videos:
        rows.extend(prepare_video(path, out, args, counts))
    manifest = out / "data_manifests" / "stereo_movies" / f"{args.split}.txt"
    write_manifest(manifest, "stereo_movies", args.split, StereoMovies.columns, rows)
    summary = {
        "videos": [str(v) for v in videos],
        "sampled": counts.pop("sampled", 0),
        "kept": counts.pop("kept", 0),
        "rejected": dict(sorted(counts.items())),
        "manifest": str(manifest),
    }
    path = out / args.split / "summary.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, json.dumps(summary, indent=1) + "\n")
    return summary


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("videos", nargs="+", type=Path, help="3D video files")
    parser.add_argument("--out", type=Path, required=True, help="dataset folder to write")
    parser.add_argument(
        "--layout", choices=LAYOUTS, default="sbs", help="side-by-side | top-bottom"
    )
    parser.add_argument("--squeezed", action="store_true", help="half-SBS/TB: stretch views back")
    parser.add_argument("--split", default="train")
    parser.add_argument("--every-s", type=float, default=1.0, help="seconds between frames")
    parser.add_argument("--skip", type=float, default=0.1, help="fraction skipped at each end")
    parser.add_argument("--max-width", type=int, default=None, help="downscale wider views")
    parser.add_argument("--num-disparities", type=int, default=None, help="multiple of 16")
    parser.add_argument("--min-disparity", type=int, default=None, help="default: -num/2")
    parser.add_argument("--lr-threshold", type=float, default=1.0, help="pixels")
    parser.add_argument("--min-valid", type=float, default=0.8, help="valid fraction to keep")
    parser.add_argument("--min-range", type=float, default=8.0, help="disparity range (px)")
    args = parser.parse_args(argv)
    if not 0.0 <= args.skip < 0.5 or args.every_s <= 0:
        parser.error("need 0 <= --skip < 0.5 and --every-s > 0")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        summary = prepare(args.videos, args.out, args)
    except VideoReadError as err:
        print(f"error: {err}")
        return 2
    rejected = ", ".join(f"{n} {k[len('rejected: ') :]}" for k, n in summary["rejected"].items())
    print(
        f"{summary['sampled']} frames sampled: {summary['kept']} kept, "
        f"{summary['sampled'] - summary['kept']} rejected ({rejected or 'none'})\n"
        f"wrote {summary['manifest']}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
