"""Render procedural scenes to disk in the layout the ``synthetic`` adapter reads.

    python scripts/make_synthetic.py --out data/synthetic --num 1000 --size 128 128 --seed 0 \\
        --kinds indoor outdoor [--stereo] [--split train] [--preset hard]

Layout (``<id>`` = ``<split>_<index:06d>``, e.g. ``train_000123``)::

    DIR/<split>/image/<id>.png        RGB, 8 bit
    DIR/<split>/depth/<id>.pfm        float32 z-depth in metres, lossless; +inf where nothing is hit
    DIR/<split>/intrinsics/<id>.json  {"intrinsics": 3x3 pixels (pixel u = centre of column u),
                                       "camera_to_world": 4x4, "kind", "seed", "baseline_m"}
    DIR/<split>/normals/<id>.pfm      float32 [H,W,3] unit normals, camera frame (x right, y down,
                                       z forward); 0 on the sky
    DIR/<split>/plane_id/<id>.png     uint16 plane id + 1 (0 = curved surface or sky)
    DIR/<split>/right/<id>.png        right view, RGB 8 bit (only with --stereo); rectified, the
                                       left pixel u sees the right pixel u - f*B/z
    DIR/data_manifests/synthetic/<split>.txt   the manifest (columns id, seed, kind, then paths
                                       relative to DIR; header: size, seed, kinds, preset, scene)

The manifest is written last (atomically), so an interrupted run leaves no manifest. Reading the
folder with ``build_dataset("synthetic", root=DIR, split=...)`` gives the same samples as
rendering them on the fly with the same options.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from gp2.data.adapters.synthetic import COLUMNS, SyntheticDataset
from gp2.data.io import write_image_rgb, write_pfm, write_png_uint16
from gp2.data.manifest import write_manifest
from gp2.data.synthetic import KINDS


def write_sample(out: Path, row: dict[str, str], views: dict, stereo: bool) -> dict[str, str]:
    """Write one rendered sample under ``out``; returns its manifest row (relative paths)."""
    split, sid = row["id"].rsplit("_", 1)[0], row["id"]
    rel = {
        "image": f"{split}/image/{sid}.png",
        "depth": f"{split}/depth/{sid}.pfm",
        "intrinsics": f"{split}/intrinsics/{sid}.json",
        "normals": f"{split}/normals/{sid}.pfm",
        "plane_id": f"{split}/plane_id/{sid}.png",
        "right": f"{split}/right/{sid}.png" if stereo else "",
    }
    write_image_rgb(out / rel["image"], views["image"])
    write_pfm(out / rel["depth"], views["depth"])
    write_pfm(out / rel["normals"], views["normals"])
    if views["plane_id"].max() >= 65535:
        raise ValueError(f"{sid}: more than 65534 planes do not fit a 16-bit PNG")
    write_png_uint16(out / rel["plane_id"], (views["plane_id"] + 1).astype(np.uint16))
    meta = {
        "intrinsics": views["intrinsics"].tolist(),
        "camera_to_world": views["camera_to_world"].tolist(),
        "kind": views["kind"],
        "seed": int(row["seed"]),
        "baseline_m": views.get("baseline"),
    }
    (out / rel["intrinsics"]).parent.mkdir(parents=True, exist_ok=True)
    (out / rel["intrinsics"]).write_text(json.dumps(meta, indent=1) + "\n")
    if stereo:
        write_image_rgb(out / rel["right"], views["right"])
    return {"id": sid, "seed": row["seed"], "kind": row["kind"], **rel}


def make_synthetic(
    out: Path,
    num: int,
    size: tuple[int, int],
    seed: int = 0,
    kinds: tuple[str, ...] = KINDS,
    split: str = "train",
    stereo: bool = False,
    baseline: float | None = None,
    preset: str = "default",
    scene: dict | None = None,
    progress: bool = True,
) -> Path:
    """Render ``num`` scenes of ``split`` into ``out``; returns the manifest path."""
    source = SyntheticDataset(
        None, split, num=num, size=size, seed=seed, kinds=tuple(kinds), baseline=baseline,
        preset=preset, scene=scene,
    )  # fmt: skip
    rows = []
    for row in tqdm(source.rows, desc=f"synthetic/{split}", disable=not progress):
        rows.append(write_sample(out, row, source.render(row, need_right=stereo), stereo))
    header = {
        "size": f"{size[0]}x{size[1]}",
        "seed": str(seed),
        "kinds": ",".join(kinds),
        "preset": preset,
        "scene": json.dumps(scene or {}, sort_keys=True),
        "baseline": json.dumps(baseline),
        "stereo": str(stereo).lower(),
    }
    path = out / "data_manifests" / "synthetic" / f"{split}.txt"
    return write_manifest(path, "synthetic", split, COLUMNS, rows, **header)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="dataset folder to write")
    parser.add_argument("--num", type=int, required=True, help="number of scenes")
    parser.add_argument("--size", type=int, nargs=2, default=(128, 128), metavar=("H", "W"))
    parser.add_argument("--seed", type=int, default=0, help="base seed (with --split)")
    parser.add_argument("--kinds", nargs="+", default=list(KINDS), choices=KINDS)
    parser.add_argument("--split", default="train", choices=("train", "val", "test"))
    parser.add_argument("--stereo", action="store_true", help="also write the right view")
    parser.add_argument("--baseline", type=float, default=None, help="metres (default: auto)")
    parser.add_argument("--preset", default="default", help="scene preset: default | hard")
    example = '{"num_objects": [8, 20]}'
    parser.add_argument("--scene", type=json.loads, default=None, help=f"JSON, e.g. '{example}'")
    args = parser.parse_args(argv)
    path = make_synthetic(
        args.out, args.num, tuple(args.size), args.seed, tuple(args.kinds), args.split,
        args.stereo, args.baseline, args.preset, args.scene,
    )  # fmt: skip
    print(f"wrote {args.num} scenes and {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
