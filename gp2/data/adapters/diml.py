"""DIML/CVL RGB-D (training): indoor (Kinect v2, served as UTS) and outdoor (ZED stereo, metric).

The "sample" release as extracted (docs/design.md §10; the full 2M-frame release
has an unverified layout and is not supported)::

    indoor:  <root>/{train,test}/{HR,LR}/<NN. Scene>/color/in_<k>_<yymmdd>_<hhmmss>_c.png
             .../<NN. Scene>/depth_filled/in_<k>_<yymmdd>_<hhmmss>_depth_filled.png
    outdoor: <root>/{train,test}/{HR,LR}/outleft/<name>.png
             <root>/{train,test}/{HR,LR}/depthmap/<name>.png   (+ confidencemap/<name>.png)

Depth is a 16-bit PNG in millimetres, 0 = missing; values above ``max_depth_m`` (the ZoeDepth
evaluation range: 10 m indoor, 80 m outdoor) are masked as out of range. Outdoor depth comes
from stereo matching, so pixels with confidence (read unchanged, divided by the dtype maximum)
below ``min_confidence`` are masked too. Neither release ships intrinsics.
Splits: ``train`` / ``test`` read the HR folders, ``train_lr`` / ``test_lr`` the LR ones.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from gp2.data.adapters.redweb import read_gray_map
from gp2.data.base import DepthDataset, RawSample
from gp2.data.io import read_image_rgb, read_png_uint16
from gp2.errors import SampleReadError
from gp2.registry import DATASETS
from gp2.structures import Supervision, TargetKind

MM_PER_M = 1000.0


def split_folder(split: str) -> tuple[str, str]:
    """``train`` -> (``train``, ``HR``); ``test_lr`` -> (``test``, ``LR``)."""
    part, _, resolution = split.partition("_")
    if part not in ("train", "test") or resolution not in ("", "lr"):
        raise ValueError(f"DIML splits are train, test, train_lr, test_lr; got {split!r}")
    return part, "LR" if resolution else "HR"


class DIML(DepthDataset):
    """One mechanism for both DIML sets, configured by the class attributes below."""

    columns = ("image", "depth")
    color_dir: ClassVar[str] = ""
    depth_dir: ClassVar[str] = ""
    color_suffix: ClassVar[str] = ".png"  # the colour file's name ends with this ...
    depth_suffix: ClassVar[str] = ".png"  # ... and its depth file's name with this instead
    confidence_dir: ClassVar[str | None] = None
    max_depth_m: ClassVar[float] = float("inf")

    def __init__(self, *args: Any, min_confidence: float = 0.5, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.min_confidence = min_confidence

    def read(self, row: dict[str, str]) -> RawSample:
        depth_path = self.path(row, "depth")
        depth_m = read_png_uint16(depth_path).astype(np.float32) / MM_PER_M
        image = read_image_rgb(self.path(row, "image"))
        _check_shape(depth_path, depth_m, image)
        mask = (depth_m > 0) & (depth_m <= self.max_depth_m)
        if self.confidence_dir is not None:
            conf_path = self.path(row, "confidence")
            confidence = read_gray_map(conf_path)
            _check_shape(conf_path, confidence, image)
            mask &= confidence / float(np.iinfo(confidence.dtype).max) >= self.min_confidence
        return {"image": image, "target": depth_m, "mask": mask}

    @classmethod
    def scan(cls, root: Path, split: str) -> list[dict[str, str]]:
        root = Path(root)
        part, resolution = split_folder(split)
        base = root / part / resolution
        if not base.is_dir():
            raise FileNotFoundError(f"{base} does not exist (expected <root>/{part}/{resolution})")
        rows = []
        for color in sorted(base.rglob(f"{cls.color_dir}/*{cls.color_suffix}")):
            if color.parent.name != cls.color_dir:
                continue
            stem = color.name[: -len(cls.color_suffix)]
            paths = {"image": color, "depth": color.parent.parent / cls.depth_dir}
            paths["depth"] = paths["depth"] / f"{stem}{cls.depth_suffix}"
            if cls.confidence_dir is not None:
                paths["confidence"] = color.parent.parent / cls.confidence_dir / color.name
            if all(p.is_file() for p in paths.values()):
                rows.append({k: p.relative_to(root).as_posix() for k, p in paths.items()})
        return rows


def _check_shape(path: Path, array: np.ndarray, image: np.ndarray) -> None:
    if array.shape != image.shape[:2]:
        raise SampleReadError(path, f"shape {array.shape} != image {image.shape[:2]}")


@DATASETS.register("diml_indoor")
class DIMLIndoor(DIML):
    """DIML indoor, hole-filled Kinect v2 depth; served as UTS (as the paper's MiDaS mix)."""

    name = "diml_indoor"
    supervision = Supervision.UTS
    target_kind = TargetKind.DEPTH
    color_dir, depth_dir = "color", "depth_filled"
    color_suffix, depth_suffix = "_c.png", "_depth_filled.png"
    max_depth_m = 10.0
    expected_counts = {"train": 1609, "test": 503, "train_lr": 1609, "test_lr": 503}


@DATASETS.register("diml_outdoor")
class DIMLOutdoor(DIML):
    """DIML outdoor, left ZED view with stereo depth in metres and its confidence map."""

    name = "diml_outdoor"
    supervision = Supervision.METRIC
    target_kind = TargetKind.DEPTH
    columns = ("image", "depth", "confidence")
    color_dir, depth_dir, confidence_dir = "outleft", "depthmap", "confidencemap"
    max_depth_m = 80.0
    expected_counts = {"train": 1505, "test": 500, "train_lr": 1505, "test_lr": 500}
