"""Taskonomy (training, metric): rendered z-buffer depth in 1/512 m with per-view intrinsics.

Both distributed layouts are read (docs/design.md §10)::

    original: <root>/<building>/<domain>/point_<P>_view_<V>_domain_<domain>.<ext>
    omnidata: <root>/<domain>/taskonomy/<building>/point_<P>_view_<V>_domain_<domain>.<ext>

with domains ``rgb`` (png), ``depth_zbuffer`` (16-bit png, value/512 = metres, 65535 = invalid)
and ``point_info`` (json; ``field_of_view_rads`` is the horizontal FoV of the square render,
so ``f = (W/2) / tan(fov/2)`` in pixels of the image read, principal point at the image centre,
which is ``(W-1)/2`` in gp2's 0-based pixel-centre convention). ``max_depth_m`` masks
out-of-range values (default 128 m, the documented range; LeReS used 28000/512 = 54.7 m).

Splits: ``<size>_<part>`` with size in tiny/medium/full/fullplus and part in train/val/test
(plain ``train`` = ``full_train``), from the official ``train_val_test_<size>.csv`` (lines end
in a bare ``\\r``) put in the root or ``<root>/splits_taskonomy/``; ``all`` = every building.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from gp2.data.adapters.megadepth import reading
from gp2.data.base import DepthDataset, RawSample
from gp2.data.io import read_image_rgb, read_png_uint16
from gp2.errors import SampleReadError
from gp2.registry import DATASETS
from gp2.structures import Supervision, TargetKind

UNITS_PER_M = 512.0
INVALID_VALUE = 65535
SIZES = ("tiny", "medium", "full", "fullplus")
PARTS = ("train", "val", "test")
DOMAINS = ("rgb", "depth_zbuffer", "point_info")
VIEW_RE = re.compile(r"^(point_\d+_view_\d+)_domain_rgb\.png$")


def intrinsics_from_fov(fov_rad: float, width: int, height: int) -> np.ndarray:
    """Pinhole K [3,3] (pixels, 0-based pixel centres) for a horizontal FoV, centred principal
    point and square pixels, as rendered images have."""
    focal = (width / 2.0) / math.tan(fov_rad / 2.0)
    return np.array(
        [[focal, 0.0, (width - 1) / 2.0], [0.0, focal, (height - 1) / 2.0], [0.0, 0.0, 1.0]],
        dtype=np.float32,
    )


def read_split_buildings(csv_path: Path, part: str) -> list[str]:
    """Buildings flagged 1 for ``part`` in an official split CSV (any line ending)."""
    with reading(csv_path):
        text = csv_path.read_bytes().decode("utf-8-sig")
        rows = list(csv.DictReader(io.StringIO(text.replace("\r\n", "\n").replace("\r", "\n"))))
        return [r["id"].strip() for r in rows if r[part].strip() == "1"]


@DATASETS.register("taskonomy")
class Taskonomy(DepthDataset):
    """Taskonomy rgb + depth_zbuffer (+ point_info intrinsics); target = metric z-depth."""

    name = "taskonomy"
    supervision = Supervision.METRIC
    target_kind = TargetKind.DEPTH
    columns = ("image", "depth", "point_info")
    path_columns = ("image", "depth", "point_info")  # an empty point_info = no intrinsics

    def __init__(self, *args: Any, max_depth_m: float = 128.0, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.max_depth_m = max_depth_m

    def read(self, row: dict[str, str]) -> RawSample:
        depth_path = self.path(row, "depth")
        raw = read_png_uint16(depth_path)
        image = read_image_rgb(self.path(row, "image"))
        if raw.shape != image.shape[:2]:
            raise SampleReadError(depth_path, f"depth {raw.shape} != image {image.shape[:2]}")
        depth_m = raw.astype(np.float32) / UNITS_PER_M
        mask = (raw != INVALID_VALUE) & (raw > 0) & (depth_m <= self.max_depth_m)
        sample = {"image": image, "target": depth_m, "mask": mask}
        if row["point_info"]:
            info_path = self.path(row, "point_info")
            with reading(info_path):
                fov = float(json.loads(info_path.read_text())["field_of_view_rads"])
            sample["intrinsics"] = intrinsics_from_fov(fov, image.shape[1], image.shape[0])
        return sample

    @classmethod
    def scan(cls, root: Path, split: str) -> list[dict[str, str]]:
        root = Path(root)
        folders = _building_folders(root)
        if split != "all":
            wanted = set(read_split_buildings(*_split_csv(root, split)))
            folders = {b: f for b, f in folders.items() if b in wanted}
        rows = []
        for building in sorted(folders):
            rows += _building_rows(root, folders[building])
        return rows


def _building_folders(root: Path) -> dict[str, dict[str, Path]]:
    """building -> {domain: folder}, whichever of the two layouts is on disk."""
    found: dict[str, dict[str, Path]] = {}
    for rgb in sorted(root.glob("rgb/taskonomy/*")):  # omnidata layout
        found[rgb.name] = {d: root / d / "taskonomy" / rgb.name for d in DOMAINS}
    for rgb in sorted(root.glob("*/rgb")):  # original per-building layout
        found.setdefault(rgb.parent.name, {d: rgb.parent / d for d in DOMAINS})
    return found


def _building_rows(root: Path, folder: dict[str, Path]) -> list[dict[str, str]]:
    rows = []
    for rgb in sorted(folder["rgb"].glob("point_*_domain_rgb.png")):
        view = VIEW_RE.match(rgb.name).group(1)
        depth = folder["depth_zbuffer"] / f"{view}_domain_depth_zbuffer.png"
        info = folder["point_info"] / f"{view}_domain_point_info.json"
        if depth.is_file():
            row = {"image": rgb, "depth": depth, "point_info": info}
            rows.append(
                {k: p.relative_to(root).as_posix() if p.is_file() else "" for k, p in row.items()}
            )
    return rows


def _split_csv(root: Path, split: str) -> tuple[Path, str]:
    size, _, part = split.rpartition("_")
    size = size or "full"
    if size not in SIZES or part not in PARTS:
        raise ValueError(
            f"taskonomy split must be 'all' or [<size>_]<part> (size in {SIZES}, "
            f"part in {PARTS}), got {split!r}"
        )
    for place in (root, root / "splits_taskonomy"):
        if (place / f"train_val_test_{size}.csv").is_file():
            return place / f"train_val_test_{size}.csv", part
    raise FileNotFoundError(
        f"taskonomy split {split!r} needs train_val_test_{size}.csv (from the taskonomy repo's "
        f"data/assets/splits_taskonomy.zip) in {root} or {root / 'splits_taskonomy'}"
    )
