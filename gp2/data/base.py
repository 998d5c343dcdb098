"""The manifest-reading dataset base that every adapter subclasses.

An adapter sets four class attributes (``name``, ``supervision``, ``target_kind``, ``columns``)
and overrides :meth:`DepthDataset.read` (decode one manifest row into numpy arrays) and
:meth:`DepthDataset.scan` (list the rows of a dataset as extracted, for make_manifest.py).
The base turns what ``read`` returns into the sample contract of DESIGN.md §2, masks every
non-finite or non-positive target, converts supervision when asked, applies the transform and
handles unreadable files (raise with the path, or skip and count).
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
import torch

from gp2.data.io import SampleReadError
from gp2.data.manifest import read_manifest, resolve_manifest
from gp2.registry import DATASETS

SUPERVISIONS = ("metric", "uts", "utss")
TARGET_KINDS = ("depth", "disparity")
Transform = Callable[[dict[str, Any], np.random.Generator], dict[str, Any]]


def stable_seed(*parts: object) -> int:
    """A 32-bit seed from any printable parts, identical on every machine and Python run."""
    return zlib.crc32("/".join(str(p) for p in parts).encode())


class DepthDataset(torch.utils.data.Dataset):
    """Map-style dataset over a manifest; items are sample dicts (DESIGN.md §2).

    Args:
        root: the dataset folder as extracted.
        split: manifest split name.
        manifest: explicit manifest path (default: looked up, see ``gp2.data.manifest``).
        transform: ``transform(sample, rng) -> sample``, e.g. the training augmentation.
        on_error: ``"raise"`` (evaluation) or ``"skip"`` (training: take the next sample and
            count the skip in ``sample["num_skipped"]``).
        supervision: serve the samples as ``"uts"`` or ``"utss"`` instead of the native
            supervision (only from depth targets: metric -> uts | utss, uts -> utss).
        uts_ratio: with ``part``, split the samples per sample into a UTS share (kept as depth)
            and a UTSS share (converted to disparity ``a/d + b``), as the paper's NYU ablation.
        part: ``"all"`` | ``"uts"`` | ``"utss"``: which share to keep when ``uts_ratio`` is set.
        seed: seed of the UTS/UTSS split and of the random conversion factors.
    """

    name: ClassVar[str] = ""
    supervision: ClassVar[str] = "metric"
    target_kind: ClassVar[str] = "depth"
    columns: ClassVar[tuple[str, ...]] = ("image", "depth")
    path_columns: ClassVar[tuple[str, ...] | None] = None  # default: all columns are paths
    expected_counts: ClassVar[dict[str, int]] = {}

    def __init__(
        self,
        root: str | Path | None,
        split: str = "train",
        manifest: str | Path | None = None,
        transform: Transform | None = None,
        on_error: Literal["raise", "skip"] = "raise",
        supervision: str | None = None,
        uts_ratio: float | None = None,
        part: Literal["all", "uts", "utss"] = "all",
        seed: int = 0,
        check_files: bool = True,
    ) -> None:
        if on_error not in ("raise", "skip"):
            raise ValueError(f"on_error must be 'raise' or 'skip', got {on_error!r}")
        self.root = Path(root) if root is not None else None
        self.split = split
        self.transform = transform
        self.on_error = on_error
        self.seed = seed
        self.rows = self._load_rows(manifest, check_files)
        self._check_supervision(supervision, uts_ratio, part)
        self.served_supervision = supervision or self.supervision
        self.uts_ratio = uts_ratio
        self.indices, self.uts_flags = self._split_parts(uts_ratio, part)

    # --- hooks for adapters ----------------------------------------------------------------

    @classmethod
    def scan(cls, root: Path, split: str) -> list[dict[str, str]]:
        """Rows (column -> path relative to ``root``) of ``split`` in a dataset as extracted."""
        raise NotImplementedError(f"{cls.__name__} cannot scan a dataset folder")

    def read(self, row: dict[str, str]) -> dict[str, Any]:
        """Decode one row: ``image`` float32 [H,W,3] in [0,1], ``target`` float32 [H,W],
        ``mask`` bool [H,W], optionally ``intrinsics`` float [3,3] in pixels."""
        raise NotImplementedError

    def sample_id(self, row: dict[str, str]) -> str:
        """Stable id: the first column's relative path without suffix, '/' -> '__'."""
        first = Path(row[self.columns[0]])
        return str(first.with_suffix("")).replace("/", "__")

    # --- the contract ----------------------------------------------------------------------

    def path(self, row: dict[str, str], column: str) -> Path:
        """Absolute path of ``column`` in ``row``."""
        return (self.root or Path(".")) / row[column]

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, index: int) -> dict[str, Any]:
        # IndexError past the end keeps ``for sample in dataset`` finite.
        if not -len(self) <= index < len(self):
            raise IndexError(f"{self.name}: index {index} out of range for {len(self)} samples")
        index %= len(self)
        return self.get(index, np.random.default_rng(stable_seed(self.name, self.seed, index)))

    def get(self, index: int, rng: np.random.Generator) -> dict[str, Any]:
        """Sample ``index`` with the transform's randomness drawn from ``rng``."""
        num_skipped = 0
        while True:
            position = (index + num_skipped) % len(self.indices)
            try:
                sample = self._load(position)
                break
            except (SampleReadError, OSError, ValueError, KeyError) as err:
                if self.on_error == "raise" or num_skipped + 1 >= min(len(self.indices), 64):
                    raise _with_path(err, self, position) from err
                num_skipped += 1
        if self.transform is not None:
            sample = self.transform(sample, rng)
        sample["num_skipped"] = num_skipped
        return sample

    def _load(self, position: int) -> dict[str, Any]:
        row = self.rows[self.indices[position]]
        raw = self.read(row)
        sample = to_sample(raw, self.target_kind, self.supervision, self.name, self.sample_id(row))
        conversion_rng = np.random.default_rng(stable_seed(self.name, self.seed, sample["id"]))
        wanted = self.served_supervision
        if self.uts_flags is not None:
            wanted = "uts" if self.uts_flags[position] else "utss"
        return convert_supervision(sample, wanted, conversion_rng)

    # --- helpers ---------------------------------------------------------------------------

    def _load_rows(self, manifest: str | Path | None, check_files: bool) -> list[dict[str, str]]:
        path = resolve_manifest(self.name, self.split, self.root, manifest)
        parsed = read_manifest(path)
        missing = [c for c in self.columns if c not in parsed.columns]
        if missing:
            raise ValueError(f"{path}: manifest lacks columns {missing}; expected {self.columns}")
        if check_files and self.root is not None:
            for line_no, row in enumerate(parsed.rows, start=1):
                for column in self.path_columns or self.columns:
                    if row[column] and not self.path(row, column).exists():
                        raise FileNotFoundError(
                            f"{path}: sample {line_no} ({column}): {self.path(row, column)} is "
                            f"missing. Is the download complete? Re-run make_manifest.py."
                        )
        return parsed.rows

    def _check_supervision(self, supervision: str | None, uts_ratio: float | None, part: str):
        if supervision is not None and supervision not in SUPERVISIONS:
            raise ValueError(f"supervision must be one of {SUPERVISIONS}, got {supervision!r}")
        converting = supervision not in (None, self.supervision) or uts_ratio is not None
        if converting and self.target_kind != "depth":
            raise ValueError(f"{self.name}: disparity targets cannot be converted to depth")
        if supervision == "metric" and self.supervision != "metric":
            raise ValueError(f"{self.name}: {self.supervision} data cannot be served as metric")
        if uts_ratio is not None and not 0.0 <= uts_ratio <= 1.0:
            raise ValueError(f"uts_ratio must be in [0, 1], got {uts_ratio}")
        if part not in ("all", "uts", "utss"):
            raise ValueError(f"part must be 'all', 'uts' or 'utss', got {part!r}")
        if part != "all" and uts_ratio is None:
            raise ValueError("part='uts'/'utss' needs uts_ratio")

    def _split_parts(
        self, uts_ratio: float | None, part: str
    ) -> tuple[list[int], list[bool] | None]:
        num = len(self.rows)
        if uts_ratio is None:
            return list(range(num)), None
        split_rng = np.random.default_rng(stable_seed(self.name, "uts_split", self.seed))
        order = split_rng.permutation(num)
        is_uts = np.zeros(num, dtype=bool)
        is_uts[order[: int(round(uts_ratio * num))]] = True
        keep = [i for i in range(num) if part == "all" or is_uts[i] == (part == "uts")]
        return keep, [bool(is_uts[i]) for i in keep]


def _with_path(err: Exception, dataset: DepthDataset, position: int) -> Exception:
    if isinstance(err, SampleReadError):
        return err
    row = dataset.rows[dataset.indices[position]]
    return SampleReadError(dataset.path(row, dataset.columns[0]), f"{type(err).__name__}: {err}")


def to_sample(
    raw: dict[str, Any], target_kind: str, supervision: str, dataset: str, sample_id: str
) -> dict[str, Any]:
    """Numpy arrays from ``read`` -> the torch sample contract, invalid targets masked."""
    image = np.asarray(raw["image"], dtype=np.float32)
    target = np.asarray(raw["target"], dtype=np.float32)
    mask = np.asarray(raw.get("mask", np.ones(target.shape, bool)), dtype=bool)
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[:2] != target.shape:
        raise ValueError(f"image {image.shape} and target {target.shape} do not match")
    mask = mask & np.isfinite(target)
    if target_kind == "depth":
        mask &= target > 0
    target = np.where(mask, target, 0.0).astype(np.float32)
    sample = {
        "image": torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1))),
        "target": torch.from_numpy(target)[None],
        "mask": torch.from_numpy(mask)[None],
        "target_kind": target_kind,
        "supervision": supervision,
        "dataset": dataset,
        "id": sample_id,
    }
    if raw.get("intrinsics") is not None:
        sample["intrinsics"] = torch.as_tensor(np.asarray(raw["intrinsics"]), dtype=torch.float32)
    for key, value in raw.items():
        if key not in ("image", "target", "mask", "intrinsics"):
            sample[key] = torch.from_numpy(value) if isinstance(value, np.ndarray) else value
    return sample


def convert_supervision(
    sample: dict[str, Any], supervision: str, rng: np.random.Generator
) -> dict[str, Any]:
    """Serve a depth sample as ``uts`` (depth x random scale) or ``utss`` (``a/d + b``).

    The random factors are what an up-to-scale or an uncalibrated-stereo dataset leaves
    unknown: scale ``s`` and ``a`` log-uniform in [0.1, 10], shift ``b`` uniform in
    [0, 1] x the median of ``a/d``.
    """
    native = sample["supervision"]
    if supervision in (native, "metric"):
        return sample
    target, mask = sample["target"], sample["mask"]
    if supervision == "uts":
        scale = float(np.exp(rng.uniform(np.log(0.1), np.log(10.0))))
        sample["target"] = torch.where(mask, target * scale, torch.zeros_like(target))
    elif supervision == "utss":
        if sample["target_kind"] != "depth":
            return sample
        a = float(np.exp(rng.uniform(np.log(0.1), np.log(10.0))))
        disparity = torch.where(mask, a / torch.where(mask, target, 1.0), 0.0)
        median = float(disparity[mask].median()) if bool(mask.any()) else 0.0
        b = float(rng.uniform(0.0, 1.0)) * median
        sample["target"] = torch.where(mask, disparity + b, torch.zeros_like(target))
        sample["target_kind"] = "disparity"
    sample["supervision"] = supervision
    return sample


def build_dataset(name: str, root: str | Path | None, split: str, **options: Any) -> DepthDataset:
    """The registered adapter ``name`` over ``root``/``split`` (see :class:`DepthDataset`)."""
    return DATASETS.get(name)(root=root, split=split, **options)


def dataset_names() -> list[str]:
    """Names of every registered dataset adapter."""
    return DATASETS.names()
