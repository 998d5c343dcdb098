"""MPI Sintel, training set, final pass (evaluation): 1,064 frames with .dpt depth.

Two layouts under ROOT (docs/design.md §10), told apart by what is there:

- as distributed, both zips extracted into ROOT::

      ROOT/training/final/<seq>/frame_%04d.png        1024x436 RGB (MPI-Sintel-training_images)
      ROOT/training/depth/<seq>/frame_%04d.dpt        (MPI-Sintel-depth-training-20150305)
      ROOT/training/camdata_left/<seq>/frame_%04d.cam

- the official GP² release's two folders (its README keeps only these)::

      ROOT/final/<seq>/frame_%04d.png
      ROOT/depth/<seq>/frame_%04d.dpt

  without ``camdata_left`` (or where a frame's ``.cam`` is absent) the sample has no
  intrinsics, so nothing that needs them (point metrics) can be scored on it.

``.dpt``: little-endian float32 tag 202021.25 (``PIEH``), int32 width, int32 height, float32[H*W]
row-major depth. ``.cam``: the same tag, 9 float64 (3x3 K) and 12 float64 (3x4 [R|t]).
Sky and far background hold huge depths; the 72 m cap is the protocol table's.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import ClassVar

import numpy as np

from gp2.data.adapters._evalbase import EvalDepthDataset, Survey, read_exact, relative
from gp2.data.base import RawSample
from gp2.data.io import read_image_rgb
from gp2.errors import SampleReadError
from gp2.registry import DATASETS

TAG = 202021.25
TAG_BYTES = struct.pack("<f", TAG)  # b"PIEH"
MAX_PIXELS = 100_000_000  # the Sintel SDK's sanity bound on width*height
CAM_BYTES = 4 + 8 * (9 + 12)
PASS = "final"
TREES = (PASS, "depth", "camdata_left")  # folders holding a frame's files
SUFFIXES = (".png", ".dpt", ".cam")
REQUIRED = ("image", "depth")  # the .cam (intrinsics) is optional
# Frames of the 23 training sequences (1,064 in all, as the GP² protocol counts).
SEQUENCE_FRAMES = {
    "alley_1": 50, "alley_2": 50, "ambush_2": 21, "ambush_4": 33, "ambush_5": 50,
    "ambush_6": 20, "ambush_7": 50, "bamboo_1": 50, "bamboo_2": 50, "bandage_1": 50,
    "bandage_2": 50, "cave_2": 50, "cave_4": 50, "market_2": 50, "market_5": 50,
    "market_6": 40, "mountain_1": 50, "shaman_2": 50, "shaman_3": 50, "sleeping_1": 50,
    "sleeping_2": 50, "temple_2": 50, "temple_3": 50,
}  # fmt: skip


def read_dpt(path: Path) -> np.ndarray:
    """A Sintel ``.dpt`` depth file as float32 ``[H,W]``; bad tag, size or length is an error."""
    data = read_exact(path)
    if len(data) < 12 or data[:4] != TAG_BYTES:
        raise SampleReadError(path, f"not a Sintel .dpt file (tag {data[:4]!r}, want b'PIEH')")
    width, height = struct.unpack("<ii", data[4:12])
    if not (width > 0 and height > 0 and width * height < MAX_PIXELS):
        raise SampleReadError(path, f"implausible .dpt size {width}x{height}")
    if len(data) != 12 + 4 * width * height:
        raise SampleReadError(
            path, f"{len(data)} bytes, a {width}x{height} .dpt has {12 + 4 * width * height}"
        )
    return np.frombuffer(data, dtype="<f4", offset=12).reshape(height, width).astype(np.float32)


def read_cam(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A Sintel ``.cam`` file: intrinsics ``K`` [3,3] (pixels) and extrinsics ``[R|t]`` [3,4]."""
    data = read_exact(path, CAM_BYTES)
    if data[:4] != TAG_BYTES:
        raise SampleReadError(path, f"not a Sintel .cam file (tag {data[:4]!r}, want b'PIEH')")
    values = np.frombuffer(data, dtype="<f8", offset=4)
    return values[:9].reshape(3, 3).astype(np.float32), values[9:].reshape(3, 4)


def layout_base(root: Path) -> Path:
    """The folder holding ``final/`` and ``depth/``: ``ROOT/training`` as distributed, ROOT
    itself in the official GP² release's two-folder layout."""
    flat = (root / PASS).is_dir() and (root / "depth").is_dir()
    return root if flat and not (root / "training").is_dir() else root / "training"


def frame_paths(base: Path, seq: str, frame: str) -> dict[str, Path]:
    """The files of frame ``frame`` (e.g. ``frame_0001``) of sequence ``seq`` under ``base``."""
    return {
        column: base / tree / seq / f"{frame}{suffix}"
        for column, tree, suffix in zip(("image", "depth", "cam"), TREES, SUFFIXES)
    }


@DATASETS.register("sintel")
class SintelFinal(EvalDepthDataset):
    """Sintel training frames, final pass, depth from .dpt (Blender units = m), K from .cam
    where there is one (either layout)."""

    name = "sintel"
    protocol = "sintel"
    columns = ("image", "depth", "cam")
    path_columns = ("image", "depth", "cam")  # an empty cam = no intrinsics
    expected_counts: ClassVar[dict[str, int]] = {"test": sum(SEQUENCE_FRAMES.values())}

    @classmethod
    def survey(cls, root: Path, split: str) -> Survey:
        cls.check_split(split)
        base = layout_base(root)
        frames = {
            (seq, f"frame_{i:04d}") for seq, n in SEQUENCE_FRAMES.items() for i in range(1, n + 1)
        }
        # Frames on disk outside the table (another release) are served too, never dropped.
        for tree, suffix in zip(TREES, SUFFIXES):
            frames |= {(p.parent.name, p.stem) for p in (base / tree).glob(f"*/*{suffix}")}
        survey = Survey()
        for seq in sorted({seq for seq, _ in frames}):
            if not any((base / t / seq).is_dir() for t in TREES):
                count = sum(1 for s, _ in frames if s == seq)
                survey.missing.append(f"sequence {seq}: all {count} frames (no folder in {TREES})")
                continue
            for frame in sorted(f for s, f in frames if s == seq):
                cls._survey_frame(survey, root, frame_paths(base, seq, frame), f"{seq}/{frame}")
        return survey

    @staticmethod
    def _survey_frame(survey: Survey, root: Path, paths: dict[str, Path], name: str) -> None:
        absent = [str(paths[c]) for c in REQUIRED if not paths[c].is_file()]
        if len(absent) == len(REQUIRED):
            survey.missing.append(f"{name} (its .png and .dpt)")
        elif absent:
            survey.missing += absent
        else:
            row = {c: relative(paths[c], root) for c in REQUIRED}
            row["cam"] = relative(paths["cam"], root) if paths["cam"].is_file() else ""
            survey.rows.append(row)

    @classmethod
    def row_id(cls, row: dict[str, str]) -> str:
        """``<seq>__frame_%04d``."""
        path = Path(row["depth"])
        return f"{path.parent.name}__{path.stem}"

    def read(self, row: dict[str, str]) -> RawSample:
        depth_path = self.path(row, "depth")
        depth = read_dpt(depth_path)
        image = read_image_rgb(self.path(row, "image"))
        if image.shape[:2] != depth.shape:
            raise SampleReadError(
                depth_path, f"depth {depth.shape} does not match its image {image.shape[:2]}"
            )
        sample = {"image": image, "target": depth, "mask": np.isfinite(depth) & (depth > 0)}
        if row["cam"]:
            sample["intrinsics"] = read_cam(self.path(row, "cam"))[0]
        return sample
