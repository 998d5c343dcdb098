"""Convert an official GP² or LeReS checkpoint into a gp2 checkpoint.

    python scripts/convert_official.py IN OUT --from gp2 --model mn_lrn|lite0_lrn|b0_lrn|...|b5_lrn
    python scripts/convert_official.py res101.pth OUT --from leres --model leres_resnext101

``IN`` is the released file as downloaded (``<name>4.pth`` of the official MODEL_ZOO: mn_lrn4,
lite0_lrn4, b0_lrn4 ... b5_lrn4, for gp2's ``<name>``); ``OUT`` is a
gp2 checkpoint that ``gp2.models.load_model(OUT)`` opens. The official head predicts
log-disparity; the converted model predicts log-depth (its head is negated), so both give the
same depth up to scale. For LeReS (``res101.pth`` of aim-uofa/AdelaiDepth) only the depth network
converts (its torchsparse shift/focal models have no gp2 counterpart); the converted model returns
the log of the official inference depth ``d - min d + 0.01``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from gp2.cli import run
from gp2.models.convert import CONVERTERS, OFFICIAL_GP2_MODELS, convert_checkpoint


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("src", type=Path, help="official checkpoint file")
    parser.add_argument("dst", type=Path, help="gp2 checkpoint to write")
    parser.add_argument("--from", dest="source", required=True, choices=CONVERTERS.names())
    parser.add_argument(
        "--model", required=True,
        help=f"{', '.join(OFFICIAL_GP2_MODELS)} (--from gp2), leres_resnext101 (--from leres)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    path = convert_checkpoint(args.src, args.dst, args.source, args.model)
    print(f"wrote {path} ({args.model}, from the official {args.source} release)")
    return 0


if __name__ == "__main__":
    raise SystemExit(run(main))
