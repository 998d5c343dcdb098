"""The on-disk layout of synthetic scenes: manifest rows, the 8-bit view, and the writer.

    make_synthetic(Path("data/synthetic"), num=1000, size=(128, 128), seed=0, split="train")

Layout (``<id>`` = ``<split>_<index:06d>``, e.g. ``train_000123``)::

    DIR/<split>/image/<id>.png        RGB, 8 bit
    DIR/<split>/depth/<id>.pfm        float32 z-depth in metres, lossless; +inf where nothing is hit
    DIR/<split>/intrinsics/<id>.json  {"intrinsics": 3x3 pixels (pixel u = centre of column u),
                                       "camera_to_world": 4x4, "kind", "seed", "baseline_m"}
    DIR/<split>/normals/<id>.pfm      float32 [H,W,3] unit normals, camera frame (x right, y down,
                                       z forward); 0 on the sky
    DIR/<split>/plane_id/<id>.png     uint16 plane id + 1 (0 = curved surface or sky)
    DIR/<split>/right/<id>.png        right view, RGB 8 bit (only with stereo); rectified, the
                                       left pixel u sees the right pixel u - f*B/z
    DIR/data_manifests/synthetic/<split>.txt   the manifest (columns id, seed, kind, then paths
                                       relative to DIR; header: size, seed, kinds, preset, scene)

The manifest is written last (atomically), so an interrupted run leaves no manifest. Reading the
folder with ``build_dataset("synthetic", root=DIR, split=...)`` gives the same samples as
rendering them on the fly with the same options: both go through :func:`render_row`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from gp2.data.io import write_image_rgb, write_pfm, write_png_uint16
from gp2.data.manifest import OWN_MANIFEST_FOLDER, write_manifest
from gp2.data.synthetic.render import render_scene, render_stereo
from gp2.data.synthetic.scenes import KINDS, SceneConfig, scene_config
from gp2.fileio import write_text_atomic

COLUMNS = ("id", "seed", "kind", "image", "depth", "intrinsics", "normals", "plane_id", "right")
PATH_COLUMNS = ("image", "depth", "intrinsics", "normals", "plane_id", "right")
SPLIT_CODES = {"train": 0, "test": 1, "val": 2}


def scene_seed(split: str, base_seed: int, index: int) -> int:
    """The scene seed of sample ``index``: disjoint between splits and base seeds by construction
    (base seed, split code and index occupy separate bit fields)."""
    if split not in SPLIT_CODES:
        raise ValueError(f"synthetic split must be one of {sorted(SPLIT_CODES)}, got {split!r}")
    if not 0 <= index < 2**32 or base_seed < 0:
        raise ValueError(f"need 0 <= index < 2**32 and seed >= 0, got {index}, {base_seed}")
    return (int(base_seed) << 36) | (SPLIT_CODES[split] << 32) | int(index)


def scene_rows(split: str, num: int, base_seed: int, kinds: tuple[str, ...]) -> list[dict]:
    """Manifest rows of ``num`` procedural samples (path columns empty); kinds alternate."""
    return [
        {
            "id": f"{split}_{i:06d}",
            "seed": str(scene_seed(split, base_seed, i)),
            "kind": kinds[i % len(kinds)],
            **{c: "" for c in PATH_COLUMNS},
        }
        for i in range(num)
    ]


def quantise_rgb(image: np.ndarray) -> np.ndarray:
    """Float RGB in [0,1] -> the values an 8-bit PNG round trip gives (as write_image_rgb)."""
    return (np.clip(image, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8).astype(np.float32) / 255.0


def render_row(
    row: dict[str, str],
    size: tuple[int, int],
    config: SceneConfig,
    baseline: float | None = None,
    need_right: bool = False,
) -> dict[str, Any]:
    """The scene of ``row`` rendered (a stereo pair when ``need_right``), images quantised to
    8 bits as on disk."""
    height, width = size
    seed, kind = int(row["seed"]), row["kind"]
    if need_right:
        out = render_stereo(seed, height, width, baseline, kind, config=config)
        out["right"] = quantise_rgb(out["right"])
    else:
        out = render_scene(seed, height, width, kind, config=config)
    out["image"] = quantise_rgb(out["image"])
    return out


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
    write_text_atomic(out / rel["intrinsics"], json.dumps(meta, indent=1) + "\n", fsync=False)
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
    """Render ``num`` scenes of ``split`` into ``out`` (layout above); returns the manifest path."""
    out, kinds = Path(out), tuple(kinds)
    unknown = [k for k in kinds if k not in KINDS]
    if unknown or not kinds:
        raise ValueError(f"kinds must be a non-empty subset of {KINDS}, got {unknown}")
    config, size = scene_config(preset, **(scene or {})), (int(size[0]), int(size[1]))
    rows = []
    for row in tqdm(
        scene_rows(split, num, seed, kinds), desc=f"synthetic/{split}", disable=not progress
    ):
        views = render_row(row, size, config, baseline, need_right=stereo)
        rows.append(write_sample(out, row, views, stereo))
    header = {
        "size": f"{size[0]}x{size[1]}",
        "seed": str(seed),
        "kinds": ",".join(kinds),
        "preset": preset,
        "scene": json.dumps(scene or {}, sort_keys=True),
        "baseline": json.dumps(baseline),
        "stereo": str(stereo).lower(),
    }
    path = out / OWN_MANIFEST_FOLDER / "synthetic" / f"{split}.txt"
    return write_manifest(path, "synthetic", split, COLUMNS, rows, **header)
