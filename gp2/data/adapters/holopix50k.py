"""Holopix50k (training, UTSS): phone stereo pairs, disparity computed once and cached.

Layout (docs/design.md §10)::

    <root>/Holopix50k/{train,val,test}/left/<id>_left.jpg    (or <root>/{train,...}/...)
    <root>/Holopix50k/{train,val,test}/right/<id>_right.jpg

There is no ground truth: the left-view disparity (pixels, larger = nearer, up to the unknown
baseline and convergence, hence UTSS) comes from ``gp2.data.stereo.disparity_from_stereo``
with a left-right consistency check, and is cached as ``<cache_dir>/<split>/<id>.<key>.npz``
(``disparity`` float32, ``valid`` bool; ``key`` hashes the stereo parameters, so changing them
never reuses a stale cache). ``cache_dir`` defaults to ``$GP2_CACHE_DIR/holopix50k`` or else
``<root>/gp2_disparity_cache``. ``scan`` (i.e. make_manifest.py) computes every pair once, with
a progress bar, and keeps only the pairs the paper keeps (``gp2.data.stereo.keep_image``: more
than 80 % valid pixels and a valid disparity range above 8 px), printing why others were dropped.
Each pair is one item of ``scan_items``/``scan_item``, so ``make_manifest.py --workers N --shard
I/N`` spreads the stereo pass over processes and machines (``gp2.data.shards``).
Ids start with '-' (Firebase push ids).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from tqdm import tqdm

from gp2.data.adapters.megadepth import reading
from gp2.data.adapters.redweb import find_subdir
from gp2.data.base import DepthDataset, RawSample
from gp2.data.io import full_size, plan_reduction, read_image_rgb
from gp2.data.shards import ItemResult, kept_rows, note_counts
from gp2.data.stereo import disparity_from_stereo, keep_image
from gp2.data.transforms import reduce_maps
from gp2.errors import SampleReadError
from gp2.fileio import atomic_path
from gp2.registry import DATASETS
from gp2.structures import Supervision, TargetKind

SPLITS = ("train", "val", "test")


def default_cache_dir(root: Path) -> Path:
    """``$GP2_CACHE_DIR/holopix50k`` if set, else a folder next to the dataset."""
    if os.environ.get("GP2_CACHE_DIR"):
        return Path(os.environ["GP2_CACHE_DIR"]) / "holopix50k"
    return Path(root) / "gp2_disparity_cache"


def params_key(params: dict[str, Any]) -> str:
    """A short stable hash of the stereo parameters (part of every cache file name)."""
    return hashlib.sha1(json.dumps(params, sort_keys=True, default=str).encode()).hexdigest()[:10]


def pair_id(left_relative: str) -> str:
    """``.../left/<id>_left.jpg`` -> ``<id>``."""
    return Path(left_relative).name[: -len("_left.jpg")]


def cached_disparity(
    left: Path, right: Path, cache_file: Path, params: dict[str, Any]
) -> tuple[np.ndarray, np.ndarray]:
    """Disparity float32 [H,W] (px) and valid bool [H,W] of the left view, computed once."""
    if cache_file.is_file():
        try:
            with reading(cache_file), np.load(cache_file) as cached:
                return cached["disparity"].astype(np.float32), cached["valid"].astype(bool)
        except SampleReadError:
            pass  # a cache truncated by an interrupted run: compute it again
    left_rgb, right_rgb = read_image_rgb(left), read_image_rgb(right)
    if left_rgb.shape != right_rgb.shape:
        raise SampleReadError(
            right, f"{right_rgb.shape[:2]} but its left view {left.name} is "
            f"{left_rgb.shape[:2]}; the two views of a rectified pair have one size",
        )  # fmt: skip
    disparity, valid = disparity_from_stereo(left_rgb, right_rgb, **params)
    disparity, valid = np.asarray(disparity, np.float32), np.asarray(valid, bool)
    valid &= np.isfinite(disparity)
    # A file object: given a name, savez would append ".npz" to the temp file's name.
    with atomic_path(cache_file) as tmp, open(tmp, "wb") as handle:
        np.savez_compressed(handle, disparity=disparity, valid=valid)
    return disparity, valid


@DATASETS.register("holopix50k")
class Holopix50k(DepthDataset):
    """Holopix50k left views; target = cached stereo disparity up to scale and shift.

    ``stereo_params`` (keyword arguments of ``disparity_from_stereo``) default to the class
    attribute, which is also what ``scan`` filters with; other values get their own cache files.
    """

    name = "holopix50k"
    supervision = Supervision.UTSS
    target_kind = TargetKind.DISPARITY
    columns = ("left", "right")
    expected_counts = {"train": 41954, "val": 4943, "test": 2471}
    stereo_params: ClassVar[dict[str, Any]] = {}  # disparity_from_stereo's defaults

    def __init__(
        self,
        *args: Any,
        cache_dir: str | Path | None = None,
        stereo_params: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(*args, **kwargs)
        self.cache_dir = Path(cache_dir) if cache_dir else default_cache_dir(self.root or ".")
        self.params = dict(self.stereo_params if stereo_params is None else stereo_params)

    def cache_file(self, row: dict[str, str]) -> Path:
        """Where the disparity of ``row`` is (or will be) cached."""
        return cache_path(self.cache_dir, self.split, row["left"], self.params)

    def read(self, row: dict[str, str]) -> RawSample:
        left, right = self.path(row, "left"), self.path(row, "right")
        disparity, valid = cached_disparity(left, right, self.cache_file(row), self.params)
        reduction = plan_reduction(left)
        image = read_image_rgb(left, reduction)
        if disparity.shape != full_size(image, reduction):
            raise SampleReadError(self.cache_file(row), f"stale cache: {disparity.shape}")
        raw = {"image": image, "target": disparity, "mask": valid}
        return reduce_maps(raw, reduction, self.target_kind)

    def sample_id(self, row: dict[str, str]) -> str:
        return f"{self.split}__{pair_id(row['left'])}"

    @classmethod
    def scan_items(cls, root: Path, split: str) -> list[str]:
        """The left views of ``split`` (paths relative to ``root``, sorted): the items of the
        stereo pass, which ``make_manifest.py`` can shard and spread over processes."""
        if split not in SPLITS:
            raise ValueError(f"holopix50k splits are {SPLITS}, got {split!r}")
        root = Path(root)
        lefts = find_subdir(root, f"{split}/left", "Holopix50k").glob("*_left.jpg")
        return sorted(left.relative_to(root).as_posix() for left in lefts)

    @classmethod
    def scan_settings(cls) -> dict[str, Any]:
        """What the scan's results depend on (part of a shard job's key)."""
        return {"stereo_params": cls.stereo_params, "filter": "keep_image defaults"}

    @classmethod
    def scan_item(cls, root: Path, split: str, left_relative: str) -> ItemResult:
        """The manifest row of one pair, or None and why the paper's filter drops it; the
        disparity is computed once into the cache (``default_cache_dir``)."""
        return pair_result(root, split, left_relative, default_cache_dir(root), cls.stereo_params)

    @classmethod
    def scan(cls, root: Path, split: str) -> list[dict[str, str]]:
        items = tqdm(cls.scan_items(root, split), desc=f"holopix50k/{split}: stereo", leave=False)
        results = [cls.scan_item(root, split, item) for item in items]
        rows = kept_rows(results)
        dropped = {note: n for note, n in note_counts(results).items() if note != "kept"}
        print(f"holopix50k/{split}: kept {len(rows)} pairs; dropped {dropped or 'none'}")
        return rows


def pair_result(
    root: Path, split: str, left_relative: str, cache_dir: Path, params: dict[str, Any]
) -> ItemResult:
    """Match one pair (or read its cached disparity) and apply the paper's filter."""
    root = Path(root)
    left = root / left_relative
    right = left.parent.parent / "right" / f"{pair_id(left.name)}_right.jpg"
    if not right.is_file():
        return ItemResult(None, "no right view")
    cache_file = cache_path(cache_dir, split, left_relative, params)
    keep, reason = keep_image(*cached_disparity(left, right, cache_file, params))
    if not keep:
        return ItemResult(None, reason.split(" (")[0])
    return ItemResult({"left": left_relative, "right": right.relative_to(root).as_posix()}, "kept")


def cache_path(cache_dir: Path, split: str, left_relative: str, params: dict[str, Any]) -> Path:
    """``<cache_dir>/<split>/<id>.<params key>.npz``."""
    return Path(cache_dir) / split / f"{pair_id(left_relative)}.{params_key(params)}.npz"
