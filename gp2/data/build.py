"""Building datasets by name: the registered adapter, then the subset wrappers its options ask."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from gp2.data.base import DepthDataset
from gp2.data.subsets import UtsRatioSplit, check_split_options
from gp2.registry import DATASETS


def build_dataset(
    name: str, root: str | Path | None, split: str, **options: Any
) -> DepthDataset | UtsRatioSplit:
    """The registered adapter ``name`` over ``root``/``split`` (see :class:`DepthDataset`).

    ``uts_ratio`` and ``part`` among ``options`` wrap it in :class:`UtsRatioSplit`; the rest go
    to the adapter.
    """
    options = dict(options)
    uts_ratio, part = options.pop("uts_ratio", None), options.pop("part", "all")
    check_split_options(uts_ratio, part)  # before the adapter reads its manifest
    dataset = DATASETS.get(name)(root=root, split=split, **options)
    return dataset if uts_ratio is None else UtsRatioSplit(dataset, uts_ratio, part)


def dataset_names() -> list[str]:
    """Names of every registered dataset adapter."""
    return DATASETS.names()
