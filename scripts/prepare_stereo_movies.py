"""Turn side-by-side or top-bottom 3D video into the UTSS ``stereo_movies`` dataset.

    python scripts/prepare_stereo_movies.py film1.mkv film2.mp4 --out data/stereo_movies \\
        [--layout sbs|tb] [--squeezed] [--split train] [--every-s 1] [--skip 0.1] \\
        [--max-width 960] [--num-disparities 64] [--min-disparity -32] [--lr-threshold 1] \\
        [--workers N] [--shard I/N | --merge] [--threads T]

What it does and every option: ``gp2/data/movies_cli.py`` (its docstring, and ``--help``).
"""

from __future__ import annotations

from gp2.cli import run
from gp2.data.movies_cli import main

if __name__ == "__main__":
    raise SystemExit(run(main))
