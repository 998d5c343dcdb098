"""Stanford 2D-3D-Semantics, perspective images (evaluation of point clouds, Table 2).

As distributed (docs/design.md §10), per area (``area_1`` ... ``area_5a``, ``area_5b``, ...)::

    area_X/data/rgb/camera_<uuid>_<room>_<i>_frame_<j>_domain_rgb.png      1080x1080 RGB
    area_X/data/depth/camera_<...>_domain_depth.png     uint16, 1/512 m (z-depth), 65535 = missing
    area_X/data/pose/camera_<...>_domain_pose.json      ``camera_k_matrix`` (3x3 K, pixels)

Split ``test`` is area 5 (``area_5a`` + ``area_5b`` as shipped, or one merged ``area_5``), as
fold 1 evaluates; ``train`` is areas 1, 2, 3, 4 and 6. The panoramas (``pano/``, ray distance)
are not used.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import ClassVar

import numpy as np

from gp2.data.adapters._evalbase import EvalDepthDataset, Survey, check_shape, guarded
from gp2.data.base import RawSample
from gp2.data.io import read_image_rgb, read_png_uint16
from gp2.errors import SampleReadError
from gp2.registry import DATASETS

DEPTH_M_PER_UNIT = 1.0 / 512.0
MISSING = 65535
SPLIT_AREAS = {"test": ("5",), "train": ("1", "2", "3", "4", "6")}
AREA_PARTS = {"5": ("area_5a", "area_5b")}  # unless extracted into a single area_5
DOMAINS = {"image": ("rgb", ".png"), "depth": ("depth", ".png"), "pose": ("pose", ".json")}


def split_areas(root: Path, split: str) -> tuple[list[Path], list[str]]:
    """Area folders of ``split`` under ``root`` and the areas not found."""
    found, absent = [], []
    for number in SPLIT_AREAS[split]:
        folders = sorted(p for p in root.glob(f"area_{number}*") if (p / "data").is_dir())
        found += folders
        names = {p.name for p in folders}
        if not folders:
            absent.append(f"{root}/area_{number}*/data (area {number})")
        elif number in AREA_PARTS and f"area_{number}" not in names:
            # Area 5 ships in two archives; one alone is half the test set.
            absent += [f"{root / part}/data" for part in AREA_PARTS[number] if part not in names]
    return found, absent


def domain_path(area: Path, stem: str, column: str) -> Path:
    """The file of ``column`` for the view ``stem`` (``camera_..._frame_<j>``) in ``area``."""
    domain, suffix = DOMAINS[column]
    return area / "data" / domain / f"{stem}_domain_{domain}{suffix}"


@DATASETS.register("stanford2d3ds")
class Stanford2D3DS(EvalDepthDataset):
    """2D-3D-S perspective views: metric z-depth (m), 65535 masked, K from the pose JSON."""

    name = "stanford2d3ds"
    protocol = "stanford2d3ds"
    columns = ("image", "depth", "pose")
    splits = ("test", "train")
    expected_counts: ClassVar[dict[str, int]] = {}  # no published count per fold

    @classmethod
    def survey(cls, root: Path, split: str) -> Survey:
        cls.check_split(split)
        areas, absent_areas = split_areas(root, split)
        survey = Survey(missing=absent_areas)
        for area in areas:
            stems = set()
            for domain, suffix in DOMAINS.values():
                tail = f"_domain_{domain}{suffix}"
                stems |= {p.name[: -len(tail)] for p in (area / "data" / domain).glob("*" + tail)}
            for stem in sorted(stems):
                paths = {column: domain_path(area, stem, column) for column in DOMAINS}
                survey.add(paths, root)
        return survey

    @classmethod
    def row_id(cls, row: dict[str, str]) -> str:
        """``<area>__camera_<uuid>_<room>_<i>_frame_<j>``."""
        path = Path(row["image"])
        return f"{path.parts[0]}__{path.name[: -len('_domain_rgb.png')]}"

    def read(self, row: dict[str, str]) -> RawSample:
        depth_path = self.path(row, "depth")
        raw = read_png_uint16(depth_path)
        depth = raw.astype(np.float32) * np.float32(DEPTH_M_PER_UNIT)
        image = read_image_rgb(self.path(row, "image"))
        if image.shape[:2] != depth.shape:
            raise SampleReadError(depth_path, f"depth {depth.shape} vs image {image.shape[:2]}")
        return {
            "image": image,
            "target": depth,
            "mask": (raw != MISSING) & (raw > 0),
            "intrinsics": read_pose_intrinsics(self.path(row, "pose")),
        }


def read_pose_intrinsics(path: Path) -> np.ndarray:
    """``camera_k_matrix`` of a 2D-3D-S pose JSON as float32 [3,3] (pixels)."""

    def load() -> np.ndarray:
        return np.asarray(json.loads(path.read_text())["camera_k_matrix"], dtype=np.float32)

    return check_shape(path, guarded(path, "camera_k_matrix", load), (3, 3), "camera_k_matrix")
