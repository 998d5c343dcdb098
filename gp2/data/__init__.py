"""Datasets as distributed, manifests, mixtures and augmentations (docs/design.md §4)."""

from gp2.data import adapters  # noqa: F401  (registers every adapter)
from gp2.data.base import DepthDataset
from gp2.data.build import build_dataset, dataset_names
from gp2.data.subsets import UtsRatioSplit
from gp2.errors import SampleReadError

__all__ = [
    "DepthDataset",
    "SampleReadError",
    "UtsRatioSplit",
    "build_dataset",
    "dataset_names",
]
