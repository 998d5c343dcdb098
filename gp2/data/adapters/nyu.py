"""NYU Depth v2 labelled set (evaluation): the official 654 test images with ``rawDepths``.

As distributed (docs/design.md §10)::

    ROOT/nyu_depth_v2_labeled.mat   MATLAB v7.3 = HDF5; h5py shows every array with its axes
                                    reversed: images (N, 3, 640, 480) uint8, rawDepths
                                    (N, 640, 480) float32 metres, 0 = missing
    ROOT/splits.mat                 MATLAB v5; testNdxs (654, 1) / trainNdxs (795, 1), 1-based
                                    (the GP² release calls it nyu-splits.mat: both names work)

The official GP² protocol scores ``rawDepths`` (not the in-painted ``depths``); its 8-px border
crop and 10 m cap come from the evaluator's protocol table. Intrinsics: the Kinect RGB camera
(toolbox ``camera_params.m``), in pixels of the full 480x640 image.
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import h5py
import numpy as np
import scipy.io

from gp2.data.adapters._evalbase import EvalDepthDataset, Survey, check_shape, guarded, pinhole
from gp2.data.base import RawSample
from gp2.errors import SampleReadError
from gp2.registry import DATASETS

LABELED_FILE = "nyu_depth_v2_labeled.mat"
SPLITS_FILES = ("splits.mat", "nyu-splits.mat")
SPLIT_KEYS = {"test": "testNdxs", "train": "trainNdxs"}
HEIGHT, WIDTH = 480, 640
# RGB camera of the Kinect, NYU toolbox camera_params.m (fx, fy, cx, cy), pixels.
KINECT_RGB = (5.1885790117450188e02, 5.1946961112127485e02, 3.2558244941119034e02,
              2.5373616633400465e02)  # fmt: skip


def find_splits_file(root: Path) -> Path | None:
    """``splits.mat`` (or the GP² release's ``nyu-splits.mat``) under ``root``, if present."""
    return next((root / n for n in SPLITS_FILES if (root / n).is_file()), None)


def read_split_indices(path: Path, split: str) -> np.ndarray:
    """0-based image indices of ``split`` from the 1-based ``testNdxs``/``trainNdxs``."""
    key = SPLIT_KEYS[split]

    def load() -> np.ndarray:
        values = scipy.io.loadmat(str(path))[key]
        return np.asarray(values, dtype=np.int64).reshape(-1) - 1

    indices = guarded(path, f"{key} (MATLAB v5)", load)
    if indices.size and indices.min() < 0:
        raise SampleReadError(path, f"{key} holds index 0; MATLAB indices start at 1")
    return indices


def count_labeled_images(path: Path) -> int:
    """Number of images in the labelled .mat (first axis in h5py's reversed order)."""

    def count() -> int:
        with h5py.File(path, "r") as f:
            return int(f["rawDepths"].shape[0])

    return guarded(path, "rawDepths (MATLAB v7.3/HDF5)", count)


@DATASETS.register("nyu")
class NYUv2(EvalDepthDataset):
    """NYUv2 labelled images of the official split, metric ``rawDepths`` (m), Kinect RGB K."""

    name = "nyu"
    protocol = "nyu"
    columns = ("mat", "index")
    path_columns = ("mat",)
    splits = ("test", "train")
    expected_counts: ClassVar[dict[str, int]] = {"test": 654, "train": 795}

    @classmethod
    def survey(cls, root: Path, split: str) -> Survey:
        cls.check_split(split)
        splits_path = find_splits_file(root)
        mat_path = root / LABELED_FILE
        if splits_path is None:
            return Survey(missing=[f"{root / SPLITS_FILES[0]} (the official train/test split)"])
        if not mat_path.is_file():
            return Survey(missing=[f"{mat_path} (all images)"])
        indices = read_split_indices(splits_path, split)
        try:
            num_images = count_labeled_images(mat_path)
        except SampleReadError as err:
            return Survey(missing=[f"{mat_path} is unreadable ({err.reason})"])
        present = [int(i) for i in indices if i < num_images]
        survey = Survey(rows=[{"mat": LABELED_FILE, "index": str(i)} for i in present])
        absent = [int(i) + 1 for i in indices if i >= num_images]
        if absent:
            survey.missing.append(
                f"{mat_path} holds {num_images} images; {len(absent)} {split} indices beyond "
                f"it (MATLAB {absent[0]}..{absent[-1]})"
            )
        return survey

    @classmethod
    def row_id(cls, row: dict[str, str]) -> str:
        """The 1-based MATLAB index of the image in the labelled set, e.g. ``"0001"``."""
        return f"{int(row['index']) + 1:04d}"

    def read(self, row: dict[str, str]) -> RawSample:
        path = self.path(row, "mat")
        index = int(row["index"])
        image, raw_depth = guarded(path, f"image {index}", lambda: _read_labeled(path, index))
        return {
            "image": image.astype(np.float32) / 255.0,
            "target": raw_depth,
            "mask": np.isfinite(raw_depth) & (raw_depth > 0),  # 0 = no Kinect return
            "intrinsics": pinhole(*KINECT_RGB),
        }


def _read_labeled(path: Path, index: int) -> tuple[np.ndarray, np.ndarray]:
    """Image ``index`` (uint8 [480,640,3]) and its rawDepths (float32 m [480,640])."""
    with h5py.File(path, "r") as f:
        images, depths = f["images"], f["rawDepths"]
        if not 0 <= index < images.shape[0]:
            raise SampleReadError(path, f"image index {index} outside 0..{images.shape[0] - 1}")
        # h5py sees MATLAB's column-major arrays with reversed axes: undo per sample.
        image = check_shape(path, images[index], (3, WIDTH, HEIGHT), "images[i]")
        depth = check_shape(path, depths[index], (WIDTH, HEIGHT), "rawDepths[i]")
    return image.transpose(2, 1, 0), np.ascontiguousarray(depth.T, dtype=np.float32)
