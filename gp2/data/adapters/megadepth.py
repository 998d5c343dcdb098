"""MegaDepth v1 (training, UTS): COLMAP MVS depth in per-reconstruction SfM units.

Layout as extracted from ``MegaDepth_v1.tar.gz`` (docs/design.md §10)::

    <root>/<scene>/dense<k>/imgs/<name>.jpg
    <root>/<scene>/dense<k>/depths/<name>.h5      dataset "depth", float, same H x W, 0 = none

The depth is planar z, but each reconstruction has its own arbitrary scale, hence ``uts``.
Ordinal ("semantic") maps share the file name and key and are recognised by negative values:
``scan`` leaves them out and ``read`` refuses them, so they never reach a depth loss.
Splits: ``final_list/<split>_list/{landscape,portrait}/imgs_MD.p`` (Python-2 pickles of relative
paths) when present under the root; without them only ``train`` exists and means every pair.
"""

from __future__ import annotations

import contextlib
import pickle
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from tqdm import tqdm

from gp2.data.base import DepthDataset, RawSample
from gp2.data.io import full_size, plan_reduction, read_image_rgb
from gp2.data.shards import ItemResult, kept_rows
from gp2.data.transforms import reduce_maps
from gp2.errors import SampleReadError
from gp2.registry import DATASETS
from gp2.structures import Supervision, TargetKind

IMAGE_SUFFIXES = (".jpg", ".JPG", ".jpeg", ".png")


DECODE_ERRORS = (
    OSError,
    ValueError,
    KeyError,
    EOFError,
    pickle.UnpicklingError,
    zipfile.BadZipFile,
)


@contextlib.contextmanager
def reading(path: str | Path) -> Iterator[None]:
    """Turn a decoding failure inside the block into ``SampleReadError`` naming ``path``
    (programming errors such as ``TypeError`` still propagate as they are)."""
    try:
        yield
    except SampleReadError:
        raise
    except DECODE_ERRORS as err:
        raise SampleReadError(path, f"{type(err).__name__}: {err}") from err


def read_megadepth_depth(path: str | Path) -> np.ndarray:
    """The ``depth`` dataset of a MegaDepth v1 h5 file as float32 [H,W] (SfM units, 0 = none)."""
    if not Path(path).is_file():
        raise SampleReadError(path, "file does not exist")
    with reading(path), h5py.File(path, "r") as f:
        if "depth" not in f:
            raise SampleReadError(path, f"no 'depth' dataset (keys: {list(f.keys())})")
        depth = np.asarray(f["depth"][()], dtype=np.float32)
    if depth.ndim != 2:
        raise SampleReadError(path, f"expected a 2-D depth map, got shape {depth.shape}")
    return depth


class _ListUnpickler(pickle.Unpickler):
    """The split lists are plain lists of strings; refuse any class (no code execution)."""

    def find_class(self, module: str, name: str) -> Any:
        raise pickle.UnpicklingError(f"refusing to load {module}.{name} from a MegaDepth list")


def _read_list(path: Path) -> list[str]:
    with reading(path), open(path, "rb") as f:
        items = _ListUnpickler(f, encoding="latin1").load()
    return [str(item) for item in items]


@DATASETS.register("megadepth")
class MegaDepth(DepthDataset):
    """MegaDepth v1 image + h5 depth pairs; target = depth up to a per-scene scale."""

    name = "megadepth"
    supervision = Supervision.UTS
    target_kind = TargetKind.DEPTH
    columns = ("image", "depth")

    def read(self, row: dict[str, str]) -> RawSample:
        depth_path = self.path(row, "depth")
        depth = read_megadepth_depth(depth_path)
        if np.nanmin(depth) < 0:
            raise SampleReadError(depth_path, "ordinal map (negative values), not a depth map")
        image_path = self.path(row, "image")
        reduction = plan_reduction(image_path)
        image = read_image_rgb(image_path, reduction)
        if full_size(image, reduction) != depth.shape:
            raise SampleReadError(depth_path, f"depth {depth.shape} != image {image.shape[:2]}")
        raw = {"image": image, "target": depth, "mask": np.isfinite(depth) & (depth > 0)}
        return reduce_maps(raw, reduction, self.target_kind)

    @classmethod
    def scan_items(cls, root: Path, split: str) -> list[str]:
        """``image<TAB>depth`` of every candidate pair, in manifest order: the items of the
        scan (reading each depth map is its cost), which make_manifest.py can shard."""
        root = Path(root)
        pairs = _listed_pairs(root, split) if (root / "final_list").is_dir() else None
        if pairs is None:
            if split != "train":
                raise ValueError(
                    f"megadepth split {split!r} needs {root}/final_list/{split}_list/ "
                    f"(from the MegaDepth training lists); without it only 'train' exists"
                )
            pairs = _all_pairs(root)
        return [f"{image}\t{depth}" for image, depth in pairs]

    @classmethod
    def scan_settings(cls) -> dict[str, Any]:
        return {"drops": "ordinal maps (negative values)"}

    @classmethod
    def scan_item(cls, root: Path, split: str, item: str) -> ItemResult:
        """The row of one pair, or None for an ordinal map."""
        image, depth = item.split("\t")
        if np.nanmin(read_megadepth_depth(Path(root) / depth)) < 0:
            return ItemResult(None, "ordinal map")
        return ItemResult({"image": image, "depth": depth}, "kept")

    @classmethod
    def scan(cls, root: Path, split: str) -> list[dict[str, str]]:
        items = tqdm(
            cls.scan_items(root, split), desc="megadepth: checking depth maps", leave=False
        )
        return kept_rows(cls.scan_item(root, split, item) for item in items)


def _all_pairs(root: Path) -> list[tuple[str, str]]:
    pairs = []
    for depth in sorted(root.glob("*/dense*/depths/*.h5")):
        images = [depth.parent.parent / "imgs" / (depth.stem + s) for s in IMAGE_SUFFIXES]
        image = next((p for p in images if p.is_file()), None)
        if image is not None:
            pairs.append((image.relative_to(root).as_posix(), depth.relative_to(root).as_posix()))
    return pairs


def _listed_pairs(root: Path, split: str) -> list[tuple[str, str]] | None:
    folder = root / "final_list" / f"{split}_list"
    if not folder.is_dir():
        return None
    pairs = []
    for orientation in ("landscape", "portrait"):
        if not (folder / orientation / "imgs_MD.p").is_file():
            continue
        images = _read_list(folder / orientation / "imgs_MD.p")
        depths = _read_list(folder / orientation / "targets_MD.p")
        if len(images) != len(depths):
            raise ValueError(f"{folder / orientation}: {len(images)} images, {len(depths)} targets")
        pairs += [
            (i, d) for i, d in zip(images, depths) if (root / i).is_file() and (root / d).is_file()
        ]
    return pairs
