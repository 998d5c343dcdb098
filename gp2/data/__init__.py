"""Datasets as distributed, manifests, mixtures and augmentations (DESIGN.md §4)."""

from gp2.data import adapters  # noqa: F401  (registers every adapter)
from gp2.data.base import DepthDataset, build_dataset, dataset_names
from gp2.data.io import SampleReadError

__all__ = ["DepthDataset", "SampleReadError", "build_dataset", "dataset_names"]
