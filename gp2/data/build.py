"""Building datasets by name: the registered adapter, then the subset wrappers its options ask."""

from __future__ import annotations

import difflib
import inspect
from pathlib import Path
from typing import Any

from gp2.data.base import DepthDataset
from gp2.data.subsets import UtsRatioSplit, check_split_options
from gp2.errors import ConfigError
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


# Options ``build_dataset`` takes itself (the subset wrapper), besides the adapter's.
SUBSET_OPTIONS = ("uts_ratio", "part")


def check_dataset_options(key: str, name: str, options: dict[str, Any]) -> None:
    """Dataset ``name`` is registered and takes every option in ``options``; a
    :class:`ConfigError` naming ``key`` (the config entry, e.g. ``data.train.0``) otherwise."""
    try:
        adapter = DATASETS.get(name)
    except KeyError as err:
        raise ConfigError(f"{key}.name: {err.args[0]}") from None
    accepted = _keyword_options(adapter)
    if accepted is None:
        return
    for option in options:
        if option not in accepted and option not in SUBSET_OPTIONS:
            known = sorted(accepted - {"root", "split"}) + list(SUBSET_OPTIONS)
            close = difflib.get_close_matches(option, known, n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            raise ConfigError(
                f"{key}.options.{option}: {name} takes no option {option!r}.{hint} "
                f"Options: {', '.join(known)}"
            )


def _keyword_options(adapter: type) -> set[str] | None:
    """Keyword names ``adapter(...)`` accepts, following ``**kwargs`` up to the dataset base;
    None when they cannot be told (a ``**kwargs`` that goes elsewhere)."""
    names: set[str] = set()
    for cls in adapter.__mro__:
        if "__init__" not in vars(cls):
            continue
        parameters = inspect.signature(cls.__init__).parameters.values()
        names |= {p.name for p in parameters if p.kind is not p.VAR_KEYWORD} - {"self"}
        if not any(p.kind is p.VAR_KEYWORD for p in parameters):
            return names
        if cls is DepthDataset:
            return None
    return None
