"""TUM RGB-D, the Li et al. 2019 (Mannequin Challenge) split as distributed (evaluation).

As distributed (docs/design.md §10): ``tum_hdf5.tgz`` extracts to ``tum_hdf5/`` with 1,815
files ``<seqid>_<frame>.jpg.h5``; the list ``test_data/test_tum_hdf5_list.txt`` (lines
``test_data/tum_hdf5/<file>``) ships with google/mannequinchallenge. ROOT may be the folder
holding ``tum_hdf5/`` (their ``test_data/``), its parent, or ``tum_hdf5/`` itself. Keys used:
``/gt/img_1`` (RGB [H,W,3]), ``/gt/gt_depth`` (metres, valid where > 1e-8, as their loader) and
``/gt/intrinsic`` (3x3 K in pixels of the stored image).
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import h5py
import numpy as np

from gp2.data.adapters._evalbase import (
    EvalDepthDataset,
    Survey,
    check_shape,
    guarded,
    relative,
    uint8_rgb,
)
from gp2.data.base import RawSample
from gp2.errors import SampleReadError
from gp2.registry import DATASETS

SUFFIX = ".jpg.h5"
LIST_NAME = "test_tum_hdf5_list.txt"
MIN_DEPTH_M = 1e-8  # Li et al.'s validity threshold
# Frames per anonymised sequence id in their list (1,815 in all).
SEQUENCE_COUNTS = {"AjJV5tXVHJU": 746, "JAOQszQe2Ug": 351, "ZL1tYG0uZu4": 301,
                   "KDWm2mJrR7s": 253, "UWcVzeKcp1Y": 164}  # fmt: skip


def find_h5_folder(root: Path) -> Path | None:
    """The folder holding the ``*.jpg.h5`` files: ROOT/tum_hdf5, ROOT/test_data/tum_hdf5 or ROOT."""
    for folder in (root / "tum_hdf5", root / "test_data" / "tum_hdf5", root):
        if folder.is_dir() and any(folder.glob("*" + SUFFIX)):
            return folder
    return None


def find_list_file(root: Path) -> Path | None:
    """Li et al.'s list file, if the user put it under ROOT or ROOT/test_data."""
    return next(
        (p for p in (root / LIST_NAME, root / "test_data" / LIST_NAME) if p.is_file()), None
    )


def listed_names(path: Path) -> list[str]:
    """File names (``<seqid>_<frame>.jpg.h5``) of the list, in its order."""
    return [Path(line.strip()).name for line in path.read_text().splitlines() if line.strip()]


@DATASETS.register("tum")
class TUMLiSplit(EvalDepthDataset):
    """The 1,815 TUM frames of Li et al. (h5), metric depth (m), K from the file."""

    name = "tum"
    protocol = "tum"
    columns = ("h5",)
    expected_counts: ClassVar[dict[str, int]] = {"test": 1815}

    @classmethod
    def survey(cls, root: Path, split: str) -> Survey:
        cls.check_split(split)
        folder = find_h5_folder(root) or root / "tum_hdf5"
        present = {p.name: p for p in folder.glob("*" + SUFFIX)} if folder.is_dir() else {}
        list_path = find_list_file(root)
        names = listed_names(list_path) if list_path else sorted(present)
        survey = Survey(rows=[{"h5": relative(present[n], root)} for n in names if n in present])
        survey.missing += [str(folder / n) for n in names if n not in present]
        if list_path is None:
            survey.missing += _count_gaps(present, folder)
        return survey

    @classmethod
    def row_id(cls, row: dict[str, str]) -> str:
        """``<seqid>_<frame>``, the file name without ``.jpg.h5``."""
        return Path(row["h5"]).name[: -len(SUFFIX)]

    def read(self, row: dict[str, str]) -> RawSample:
        path = self.path(row, "h5")
        image, depth, intrinsics = guarded(path, "the Li et al. h5 keys", lambda: _read_h5(path))
        height, width = depth.shape
        check_shape(path, image, (height, width, 3), "/gt/img_1")
        check_shape(path, intrinsics, (3, 3), "/gt/intrinsic")
        if not (0 < intrinsics[0, 2] < width and 0 < intrinsics[1, 2] < height):
            raise SampleReadError(
                path, f"/gt/intrinsic {intrinsics.tolist()} does not fit {width}x{height}"
            )
        return {
            "image": uint8_rgb(path, image),
            "target": depth,
            "mask": np.isfinite(depth) & (depth > MIN_DEPTH_M),
            "intrinsics": intrinsics,
        }


def _read_h5(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    with h5py.File(path, "r") as f:
        image = np.asarray(f["/gt/img_1"])
        depth = np.asarray(f["/gt/gt_depth"], dtype=np.float32)
        intrinsics = np.asarray(f["/gt/intrinsic"], dtype=np.float32)
    if depth.ndim != 2:
        raise SampleReadError(path, f"/gt/gt_depth has shape {depth.shape}, expected (H, W)")
    return image, depth, intrinsics


def _count_gaps(present: dict[str, Path], folder: Path) -> list[str]:
    """Without the list file, compare frames per sequence id with the split's counts."""
    gaps = []
    for seq, expected in SEQUENCE_COUNTS.items():
        found = sum(1 for n in present if n.startswith(seq + "_"))
        if found < expected:
            gaps.append(
                f"{expected - found} of {expected} frames of sequence {seq} in {folder} "
                f"(add {LIST_NAME} from google/mannequinchallenge to name them)"
            )
    return gaps
