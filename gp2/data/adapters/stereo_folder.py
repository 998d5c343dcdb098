"""``stereo_folder`` (training, UTSS): your own rectified stereo pairs, turned into disparity by
the stereo pass that Holopix50k and the 3D films go through (docs/design.md §4).

Layout (the rules every folder dataset shares: ``gp2/data/adapters/_folderbase.py``)::

    <root>/dataset.yaml          kind: stereo (optionally stereo: {...}, filter: {...})
    <root>/left/<name>.png       or .jpg / .jpeg; the left views; <name> may hold subfolders
    <root>/right/<name>.png      the right view of each, rectified, of the same size
    <root>/masks/<name>.png      optional, non-zero = valid (a watermark, a car bonnet)
    <root>/intrinsics.txt        optional, one K of the left view (or intrinsics/<name>.txt)

``make_manifest.py stereo_folder --root DIR`` matches every pair once (two-way SGBM with the
left-right check, ``gp2.data.stereo.disparity_from_stereo`` with ``dataset.yaml``'s ``stereo``
settings), caches the result and keeps the pairs the paper's filter keeps
(``gp2.data.stereo.keep_image`` with the ``filter`` settings: more than 80 % of the pixels
valid, a disparity range above 8 px), printing why the others were dropped; ``--workers N``
and ``--shard I/N`` spread it (``gp2.data.shards``). The target is the left view's disparity
in pixels, ``left(u) <-> right(u - d)``, known up to scale and shift: UTSS. Cache:
``<cache_dir>/<name>.<settings key>.npz`` (``disparity``, ``valid``), ``cache_dir`` by default
``<root>/.gp2_cache/stereo_folder/`` or, with ``$GP2_CACHE_DIR`` set, a folder of this root
under ``$GP2_CACHE_DIR/stereo_folder/``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from gp2.data.adapters._folderbase import (
    IMAGE_SUFFIXES,
    INTRINSICS,
    MASKS,
    SPLIT,
    Declaration,
    FolderDataset,
    Part,
    cache_folder,
)
from gp2.data.adapters.holopix50k import cached_disparity, params_key
from gp2.data.shards import ItemResult
from gp2.data.stereo import keep_image
from gp2.paths import contained
from gp2.registry import DATASETS
from gp2.structures import Supervision, TargetKind

LEFT = Part("left", "left", IMAGE_SUFFIXES, "left view")
RIGHT = Part("right", "right", IMAGE_SUFFIXES, "right view")


def default_cache_dir(root: Path) -> Path:
    """Where the disparity of a stereo folder is cached unless ``cache_dir`` says otherwise."""
    return cache_folder(root, "stereo_folder")


def cache_file(cache_dir: Path, left_relative: str, settings: dict[str, Any]) -> Path:
    """``<cache_dir>/<name>.<settings key>.npz`` of the pair whose left view is ``left/<name>``."""
    name = Path(left_relative).relative_to(LEFT.folder).with_suffix("")
    return Path(cache_dir) / f"{name.as_posix()}.{params_key(settings)}.npz"


@DATASETS.register("stereo_folder")
class StereoFolder(FolderDataset):
    """Left views of rectified pairs; target = their matched disparity (module docstring)."""

    name = "stereo_folder"
    kind = "stereo"
    supervision = Supervision.UTSS
    target_kind = TargetKind.DISPARITY
    parts = (LEFT, RIGHT, MASKS, INTRINSICS)
    columns = tuple(part.column for part in parts)
    target_fix = "the left view changed since it was matched: delete this cache file"

    def __init__(
        self,
        root: str | Path | None,
        split: str = SPLIT,
        cache_dir: str | Path | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(root, split, **kwargs)
        self.cache_dir = Path(cache_dir) if cache_dir else None

    @classmethod
    def read_target(
        cls, root: Path, row: dict[str, str], declaration: Declaration, cache_dir: Path | None
    ) -> tuple[np.ndarray, np.ndarray, Path]:
        """The left view's disparity (px, 0 where invalid) and the left-right check's mask,
        matched once and then read from the cache."""
        left = contained(root, row["left"], "stereo_folder left")
        right = contained(root, row["right"], "stereo_folder right")
        cached = cache_file(cache_dir or default_cache_dir(root), row["left"], declaration.stereo)
        disparity, valid = cached_disparity(left, right, cached, declaration.stereo)
        return disparity, valid, cached

    @classmethod
    def check_row(cls, root: Path, row: dict[str, str], declaration: Declaration) -> ItemResult:
        """Match the pair (into the cache) and apply the paper's filter to the check's mask."""
        disparity, valid, _ = cls.read_target(root, row, declaration, None)
        keep, reason = keep_image(disparity, valid, **declaration.filter)
        if not keep:
            return ItemResult(None, reason.split(" (")[0])
        cls.read_row(root, row, declaration, None)  # the mask and K files, checked once
        return ItemResult(row, "kept")
