"""iBims-1 core (evaluation): 100 indoor images, metric depth with the dataset's validity masks.

Either release, as distributed (docs/design.md §10), under ROOT (or ROOT/<release folder>)::

    ibims1_core_mat/imagelist.txt, <name>.mat   MATLAB v5; struct ``data`` with rgb (HxWx3 uint8),
                                                depth (m, 0 = missing), calib (3x3 K),
                                                mask_invalid, mask_transp, ...
    ibims1_core_raw/imagelist.txt, rgb/<name>.png, depth/<name>.png (uint16, m = v * 50 / 65535),
                    mask_invalid/<name>.png, mask_transp/<name>.png, calib/<name>.txt (K, CSV)

Despite their names, ``mask_invalid == 1`` and ``mask_transp == 1`` mark *usable* pixels, so the
valid mask is ``mask_transp & mask_invalid & depth > 0`` (the official scripts' product). The .mat
release is used when both are present. The 10 m cap is the protocol table's.
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import cv2
import numpy as np
import scipy.io

from gp2.data.adapters._evalbase import (
    EvalDepthDataset,
    Survey,
    check_shape,
    guarded,
    relative,
    uint8_rgb,
)
from gp2.data.base import RawSample
from gp2.data.io import read_image_rgb, read_png_uint16
from gp2.errors import SampleReadError
from gp2.registry import DATASETS

MAT_DIR, RAW_DIR = "ibims1_core_mat", "ibims1_core_raw"
IMAGE_LIST = "imagelist.txt"
RAW_DEPTH_M_PER_UNIT = 50.0 / 65535.0
RAW_FILES = {"image": "rgb/{}.png", "depth": "depth/{}.png", "mask_invalid": "mask_invalid/{}.png",
             "mask_transp": "mask_transp/{}.png", "calib": "calib/{}.txt"}  # fmt: skip
MAT_FIELDS = ("rgb", "depth", "calib", "mask_invalid", "mask_transp")
COLUMNS = ("mat", *RAW_FILES)


def find_release(root: Path) -> tuple[str, Path] | None:
    """(``"mat"`` | ``"raw"``, folder holding ``imagelist.txt``) of the release under ``root``."""
    for kind, folder in (("mat", MAT_DIR), ("raw", RAW_DIR)):
        for place in (root / folder, root):
            looks_raw = (place / "depth").is_dir()
            if (place / IMAGE_LIST).is_file() and looks_raw == (kind == "raw"):
                return kind, place
    return None


def image_names(path: Path) -> list[str]:
    """Names in ``imagelist.txt`` (suffixes, if any, dropped)."""
    lines = [line.strip() for line in path.read_text().splitlines() if line.strip()]
    return [Path(line).stem for line in lines]


def sample_files(kind: str, folder: Path, name: str) -> dict[str, Path]:
    """The files of sample ``name`` by column (only the columns of that release)."""
    if kind == "mat":
        return {"mat": folder / f"{name}.mat"}
    return {column: folder / pattern.format(name) for column, pattern in RAW_FILES.items()}


@DATASETS.register("ibims1")
class IBims1(EvalDepthDataset):
    """iBims-1 core images, metric depth (m) with its masks applied, K from calib."""

    name = "ibims1"
    protocol = "ibims1"
    columns = COLUMNS
    expected_counts: ClassVar[dict[str, int]] = {"test": 100}

    @classmethod
    def survey(cls, root: Path, split: str) -> Survey:
        cls.check_split(split)
        release = find_release(root)
        if release is None:
            return Survey(missing=[f"{root / MAT_DIR / IMAGE_LIST} (or {RAW_DIR}/{IMAGE_LIST})"])
        kind, folder = release
        survey = Survey()
        for name in image_names(folder / IMAGE_LIST):
            files = sample_files(kind, folder, name)
            absent = [str(p) for p in files.values() if not p.is_file()]
            if absent:
                survey.missing += absent
                continue
            row = dict.fromkeys(COLUMNS, "")
            row.update({column: relative(p, root) for column, p in files.items()})
            survey.rows.append(row)
        return survey

    @classmethod
    def row_id(cls, row: dict[str, str]) -> str:
        """The image name of ``imagelist.txt``, e.g. ``corridor_01``."""
        return Path(row["mat"] or row["depth"]).stem

    def read(self, row: dict[str, str]) -> RawSample:
        if row["mat"]:
            image, depth, usable, intrinsics = _read_mat(self.path(row, "mat"))
        else:
            image, depth, usable, intrinsics = _read_raw({c: self.path(row, c) for c in RAW_FILES})
        return {
            "image": image,
            "target": depth,
            "mask": usable & np.isfinite(depth) & (depth > 0),
            "intrinsics": intrinsics,
        }


def _read_mat(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    def load() -> dict[str, np.ndarray]:
        data = scipy.io.loadmat(str(path))["data"]
        names = data.dtype.names or ()
        absent = [f for f in MAT_FIELDS if f not in names]
        if absent:
            raise KeyError(f"struct 'data' lacks fields {absent}")
        return {f: np.asarray(data[f][0][0]) for f in MAT_FIELDS}

    fields = guarded(path, "the iBims-1 struct 'data' (MATLAB v5)", load)
    depth = fields["depth"].astype(np.float32)
    if depth.ndim != 2:
        raise SampleReadError(path, f"depth has shape {depth.shape}, expected (H, W)")
    image = check_shape(path, uint8_rgb(path, fields["rgb"]), (*depth.shape, 3), "rgb")
    usable = [check_shape(path, fields[m], depth.shape, m) != 0 for m in MAT_FIELDS[3:]]
    intrinsics = check_shape(path, fields["calib"].astype(np.float32), (3, 3), "calib")
    return image, depth, usable[0] & usable[1], intrinsics


def read_usable(path: Path, shape: tuple[int, ...]) -> np.ndarray:
    """A mask PNG of the raw release as bool (non-zero = usable), at its stored bit depth.

    Read unchanged: a grey-scale decode would turn a 16-bit mask of 0/1 into all zeros.
    """

    def decode() -> np.ndarray:
        mask = cv2.imdecode(np.fromfile(str(path), dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        if mask is None:
            raise ValueError("not a decodable image (corrupt or truncated?)")
        return mask if mask.ndim == 2 else mask.max(axis=2)

    return check_shape(path, guarded(path, "mask PNG", decode), shape, "mask") != 0


def _read_raw(paths: dict[str, Path]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    depth = read_png_uint16(paths["depth"]).astype(np.float32) * np.float32(RAW_DEPTH_M_PER_UNIT)
    image = read_image_rgb(paths["image"])
    check_shape(paths["image"], image, (*depth.shape, 3), "rgb")
    usable = [read_usable(paths[m], depth.shape) for m in ("mask_invalid", "mask_transp")]
    calib = paths["calib"]
    intrinsics = guarded(
        calib, "K (3x3, comma-separated)", lambda: np.loadtxt(calib, delimiter=",")
    )
    intrinsics = check_shape(calib, intrinsics.astype(np.float32), (3, 3), "calib")
    return image, depth, usable[0] & usable[1], intrinsics
