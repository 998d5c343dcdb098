"""Dataset wrappers that select or re-label the samples of an adapter.

:class:`UtsRatioSplit` is the paper's UTS-ratio ablation (docs/design.md §9): a seeded share
``uts_ratio`` of a depth dataset's samples stays depth (UTS), the rest is served as disparity
``a/d + b`` (UTSS), and ``part`` keeps one share or both. ``build_dataset`` applies it when its
options hold ``uts_ratio`` or ``part``, so configs keep writing them next to the adapter's own
options.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
import torch

from gp2.data.base import DepthDataset, item_at, stable_seed
from gp2.structures import Sample, Supervision, TargetKind

Part = Literal["all", "uts", "utss"]
PARTS: tuple[str, ...] = ("all", "uts", "utss")


def uts_split(
    name: str, seed: int, num: int, uts_ratio: float, part: str
) -> tuple[list[int], list[bool]]:
    """The kept sample positions and their UTS flags: a seeded ``round(uts_ratio * num)`` of
    ``num`` samples are UTS, chosen by a permutation that depends only on ``(name, seed)``."""
    check_split_options(uts_ratio, part)
    order = np.random.default_rng(stable_seed(name, "uts_split", seed)).permutation(num)
    is_uts = np.zeros(num, dtype=bool)
    is_uts[order[: int(round(uts_ratio * num))]] = True
    keep = [i for i in range(num) if part == "all" or is_uts[i] == (part == "uts")]
    return keep, [bool(is_uts[i]) for i in keep]


def check_split_options(uts_ratio: float | None, part: str) -> None:
    """``ValueError`` for a ratio outside [0, 1], an unknown part, or a part without a ratio."""
    if part not in PARTS:
        raise ValueError(f"part must be one of {PARTS}, got {part!r}")
    if uts_ratio is None:
        if part != "all":
            raise ValueError("part='uts'/'utss' needs uts_ratio")
        return
    if not 0.0 <= uts_ratio <= 1.0:
        raise ValueError(f"uts_ratio must be in [0, 1], got {uts_ratio}")


class UtsRatioSplit(torch.utils.data.Dataset):
    """A depth dataset split per sample into a UTS share (depth) and a UTSS share (disparity).

    Args:
        dataset: the adapter; its targets must be depth (metric or UTS).
        uts_ratio: share of the samples served as UTS, in [0, 1].
        part: ``"all"`` keeps both shares, ``"uts"`` / ``"utss"`` keeps one.

    The split is seeded by the adapter's ``name`` and ``seed``; the conversion factors of each
    sample by the adapter as always (its name, seed and the sample id). Indexing, ``get`` and
    the training transform behave as the adapter's own; other attributes (``rows``, ``root``,
    ``sample_id``, ...) are the adapter's. ``indices`` are the kept row positions of the adapter
    and ``uts_flags`` their UTS flags.
    """

    def __init__(self, dataset: DepthDataset, uts_ratio: float, part: Part = "all") -> None:
        if dataset.target_kind != TargetKind.DEPTH:
            raise ValueError(f"{dataset.name}: disparity targets cannot be converted to depth")
        self.dataset = dataset
        self.uts_ratio = uts_ratio
        self.part = part
        self.indices, self.uts_flags = uts_split(
            dataset.name, dataset.seed, len(dataset), uts_ratio, part
        )
        self.supervisions = [
            (Supervision.UTS if flag else Supervision.UTSS).value for flag in self.uts_flags
        ]

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, index: int) -> Sample:
        return item_at(self, index)

    def get(self, index: int, rng: np.random.Generator) -> Sample:
        """Kept sample ``index`` as its share's supervision, the transform drawing from ``rng``."""
        return self.dataset.get(index, rng, positions=self.indices, supervisions=self.supervisions)

    def __getattr__(self, name: str) -> Any:
        if name == "dataset":  # not set yet (unpickling): no recursion through __getattr__
            raise AttributeError(name)
        return getattr(self.dataset, name)

    def __repr__(self) -> str:
        return (
            f"UtsRatioSplit({self.dataset.name!r}, uts_ratio={self.uts_ratio}, "
            f"part={self.part!r}, {len(self)} samples)"
        )
