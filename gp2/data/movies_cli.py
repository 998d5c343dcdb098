"""Turn side-by-side or top-bottom 3D video into the UTSS ``stereo_movies`` dataset.

    python scripts/prepare_stereo_movies.py film1.mkv film2.mp4 --out data/stereo_movies \\
        [--layout sbs|tb] [--squeezed] [--split train] [--every-s 1] [--skip 0.1] \\
        [--max-width 960] [--num-disparities 64] [--min-disparity -32] [--lr-threshold 1] \\
        [--workers N] [--shard I/N | --merge] [--threads T]

Per video: one frame per second (``--every-s``), skipping the first and last 10 % (``--skip``:
opening and closing credits); split into left and right views (``--squeezed``: half-SBS/TB, each
view stretched back to the full frame aspect); left-view disparity from two-way SGBM with a
left-right check (``gp2.data.stereo``); the paper's filter (> 80 % valid pixels, range > 8 px).
Kept frames are written in the layout of ``gp2/data/adapters/stereo_movies.py`` with the manifest
``<out>/data_manifests/stereo_movies/<split>.txt``; rejected frames are counted by reason, never
written. A summary is printed and saved as ``<out>/<split>/summary.json``.

The sampled frames of all videos (sorted by video name, then frame) are the items of a sharded
job (``gp2.data.shards``): ``--workers N`` matches on ``N`` processes while this one decodes,
``--shard I/N`` does the ``I``-th of ``N`` blocks (one machine of a job array each), and
``--merge`` (same videos and options) writes the manifest and summary from the shards' records in
``<out>/<split>/.shards/``. A rerun resumes. Without ``--shard`` the run merges itself.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gp2.data.movies import (
    FRAME_OPTIONS,
    VideoReadError,
    movie_job,
    prepare_frame,
    refuse_empty,
    write_outputs,
)
from gp2.data.shards import Shard, add_shard_arguments, merge_shards, run_shard, shard_from_args

LAYOUTS = ("sbs", "tb")


def prepare(videos: list[Path], out: Path, args: argparse.Namespace) -> dict | None:
    """Run this shard (or all, or only the merge); the summary once merged, else None."""
    shard = shard_from_args(args)
    job, tasks = movie_job(videos, out, {key: getattr(args, key) for key in FRAME_OPTIONS})
    if not args.merge:
        run_shard(
            job,
            shard or Shard(),
            tasks,
            prepare_frame,
            workers=args.workers,
            threads=args.threads,
            desc="stereo_movies",
        )
        if shard is not None:
            print(
                f"shard {shard} done ({job.record_path(shard)}); when all {shard.count} are, "
                "rerun this command with --merge instead of --shard"
            )
            return None
    return write_outputs(videos, out, args.split, merge_shards(job, None if args.merge else 1))


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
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
    add_shard_arguments(parser, "the manifest and summary")
    args = parser.parse_args(argv)
    if not 0.0 <= args.skip < 0.5 or args.every_s <= 0:
        parser.error("need 0 <= --skip < 0.5 and --every-s > 0")
    shard_from_args(args)  # bad --shard/--workers/--merge fail before any video is opened
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        summary = prepare(args.videos, args.out, args)
    except VideoReadError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if summary is None:
        return 0
    rejected = ", ".join(f"{n} {k[len('rejected: ') :]}" for k, n in summary["rejected"].items())
    print(
        f"{summary['sampled']} frames sampled: {summary['kept']} kept, "
        f"{summary['sampled'] - summary['kept']} rejected ({rejected or 'none'})"
    )
    refuse_empty(summary, args.layout, args.squeezed)  # nothing kept: the layout to try
    print(f"wrote {summary['manifest']}")
    return 0
