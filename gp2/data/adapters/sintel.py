"""MPI Sintel, training set, final pass (evaluation): 1,064 frames with .dpt depth.

As distributed (docs/design.md §10), both zips extracted into ROOT::

    ROOT/training/final/<seq>/frame_%04d.png          1024x436 RGB (MPI-Sintel-training_images)
    ROOT/training/depth/<seq>/frame_%04d.dpt          (MPI-Sintel-depth-training-20150305)
    ROOT/training/camdata_left/<seq>/frame_%04d.cam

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
from gp2.data.io import SampleReadError, read_image_rgb
from gp2.registry import DATASETS

TAG = 202021.25
TAG_BYTES = struct.pack("<f", TAG)  # b"PIEH"
MAX_PIXELS = 100_000_000  # the Sintel SDK's sanity bound on width*height
CAM_BYTES = 4 + 8 * (9 + 12)
PASS = "final"
TREES = (PASS, "depth", "camdata_left")  # folders under training/ holding a frame's files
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


def frame_paths(root: Path, seq: str, frame: str) -> dict[str, Path]:
    """The three files of frame ``frame`` (e.g. ``frame_0001``) of sequence ``seq``."""
    training = root / "training"
    return {
        "image": training / PASS / seq / f"{frame}.png",
        "depth": training / "depth" / seq / f"{frame}.dpt",
        "cam": training / "camdata_left" / seq / f"{frame}.cam",
    }


@DATASETS.register("sintel")
class SintelFinal(EvalDepthDataset):
    """Sintel training frames, final pass, depth from .dpt (Blender units = m), K from .cam."""

    name = "sintel"
    protocol = "sintel"
    columns = ("image", "depth", "cam")
    expected_counts: ClassVar[dict[str, int]] = {"test": sum(SEQUENCE_FRAMES.values())}

    @classmethod
    def survey(cls, root: Path, split: str) -> Survey:
        cls.check_split(split)
        frames = {
            (seq, f"frame_{i:04d}") for seq, n in SEQUENCE_FRAMES.items() for i in range(1, n + 1)
        }
        # Frames on disk outside the table (another release) are served too, never dropped.
        for tree, suffix in zip(TREES, (".png", ".dpt", ".cam")):
            frames |= {
                (p.parent.name, p.stem) for p in (root / "training" / tree).glob(f"*/*{suffix}")
            }
        survey = Survey()
        for seq in sorted({seq for seq, _ in frames}):
            if not any((root / "training" / t / seq).is_dir() for t in TREES):
                count = sum(1 for s, _ in frames if s == seq)
                survey.missing.append(f"sequence {seq}: all {count} frames (no folder in {TREES})")
                continue
            for frame in sorted(f for s, f in frames if s == seq):
                paths = frame_paths(root, seq, frame)
                absent = [str(p) for p in paths.values() if not p.is_file()]
                if len(absent) == len(paths):
                    survey.missing.append(f"{seq}/{frame} (its .png, .dpt and .cam)")
                elif absent:
                    survey.missing += absent
                else:
                    survey.rows.append({k: relative(p, root) for k, p in paths.items()})
        return survey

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
        intrinsics, _ = read_cam(self.path(row, "cam"))
        return {
            "image": image,
            "target": depth,
            "mask": np.isfinite(depth) & (depth > 0),
            "intrinsics": intrinsics,
        }
