"""The manifest-reading dataset base that every adapter subclasses.

An adapter sets four class attributes (``name``, ``supervision``, ``target_kind``, ``columns``)
(and ``gt_scale`` when its GT ships on a coarser grid than its images: ETH3D's release) and
overrides :meth:`DepthDataset.read` (decode one manifest row into numpy arrays) and
:meth:`DepthDataset.scan` (list the rows of a dataset as extracted, for make_manifest.py).
The base turns what ``read`` returns into the sample contract of docs/design.md §2, masks every
non-finite or non-positive target, converts supervision when asked, applies the transform and
handles unreadable files (raise with the path, or skip and count). Serving a share of the
samples as UTS and the rest as UTSS (the ablation of §9) is the wrapper
``gp2.data.subsets.UtsRatioSplit``.
"""

from __future__ import annotations

import os
import zlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, ClassVar, Literal, Protocol

import numpy as np
import torch

from gp2.data.io import check_regular_file
from gp2.data.manifest import read_manifest, resolve_manifest
from gp2.errors import PathEscapeError, SampleReadError
from gp2.geometry import depth_to_disparity
from gp2.paths import check_relative_name, contained
from gp2.structures import Sample, Supervision, TargetKind, gt_grid_fits

SUPERVISIONS = tuple(kind.value for kind in Supervision)
TARGET_KINDS = tuple(kind.value for kind in TargetKind)
Transform = Callable[[Sample, np.random.Generator], Sample]
# What a dataset's ``read`` returns: numpy arrays (and plain values) before to_sample.
RawSample = dict[str, Any]


class SkipLog:
    """Appends ``dataset<TAB>path<TAB>reason`` lines naming each unreadable sample skipped.

    One ``O_APPEND`` write per line, so loader workers (separate processes holding a pickled
    copy) can share the file without interleaving.
    """

    HEADER = "dataset\tpath\treason\n"

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def record(self, dataset: str, path: str | Path, reason: str) -> None:
        fields = (dataset, str(path), reason)
        line = "\t".join(" ".join(str(f).split()) for f in fields) + "\n"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            if os.fstat(fd).st_size == 0:
                line = self.HEADER + line
            os.write(fd, line.encode())
        finally:
            os.close(fd)

    def entries(self) -> list[tuple[str, str, str]]:
        """``(dataset, path, reason)`` per recorded skip, in order (repeats included)."""
        if not self.path.is_file():
            return []
        lines = self.path.read_text(encoding="utf-8").splitlines()[1:]
        return [tuple(line.split("\t", 2)) for line in lines if line.count("\t") >= 2]


def stable_seed(*parts: object) -> int:
    """A 32-bit seed from any printable parts, identical on every machine and Python run."""
    return zlib.crc32("/".join(str(p) for p in parts).encode())


class DepthDataset(torch.utils.data.Dataset):
    """Map-style dataset over a manifest; items are samples (docs/design.md §2).

    Args:
        root: the dataset folder as extracted.
        split: manifest split name.
        manifest: explicit manifest path (default: looked up, see ``gp2.data.manifest``).
        transform: ``transform(sample, rng) -> sample``, e.g. the training augmentation.
        on_error: ``"raise"`` (evaluation) or ``"skip"`` (training: take the next sample and
            count the skip in ``sample["num_skipped"]``).
        supervision: serve the samples as ``"uts"`` or ``"utss"`` instead of the native
            supervision (only from depth targets: metric -> uts | utss, uts -> utss).
        seed: seed of the random conversion factors (and of ``UtsRatioSplit``'s split).
        check_files: check at construction that every file the manifest names exists.
    """

    name: ClassVar[str] = ""
    supervision: ClassVar[str] = Supervision.METRIC
    target_kind: ClassVar[str] = TargetKind.DEPTH
    columns: ClassVar[tuple[str, ...]] = ("image", "depth")
    path_columns: ClassVar[tuple[str, ...] | None] = None  # default: all columns are paths
    expected_counts: ClassVar[dict[str, int]] = {}
    gt_scale: ClassVar[int] = 1
    """The GT's grid is the image's coarsened this many times (``gp2.structures.gt_grid_fits``):
    the image is served at its full resolution, what a network is given, and the target, mask
    and scores stay on the GT's grid. Evaluation only (the augmentations assume one grid)."""
    skip_log: SkipLog | None = None
    """Where skipped samples are named (the trainer sets ``run_dir/skipped.tsv``)."""

    def __init__(
        self,
        root: str | Path | None,
        split: str = "train",
        manifest: str | Path | None = None,
        transform: Transform | None = None,
        on_error: Literal["raise", "skip"] = "raise",
        supervision: str | None = None,
        seed: int = 0,
        check_files: bool = True,
    ) -> None:
        if on_error not in ("raise", "skip"):
            raise ValueError(f"on_error must be 'raise' or 'skip', got {on_error!r}")
        if transform is not None and self.gt_scale != 1:
            raise ValueError(
                f"{self.name}: its GT is on a {self.gt_scale}x coarser grid than its images, "
                "which the transforms do not handle; it is an evaluation set (no transform)"
            )
        self.root = Path(root) if root is not None else None
        self.split = split
        self.transform = transform
        self.on_error = on_error
        self.seed = seed
        self.rows = self._load_rows(manifest, check_files)
        self.served_supervision = self._check_supervision(supervision)

    # --- hooks for adapters ----------------------------------------------------------------

    @classmethod
    def scan(cls, root: Path, split: str) -> list[dict[str, str]]:
        """Rows (column -> path relative to ``root``) of ``split`` in a dataset as extracted."""
        raise NotImplementedError(f"{cls.__name__} cannot scan a dataset folder")

    def read(self, row: dict[str, str]) -> RawSample:
        """Decode one row: ``image`` float32 [H,W,3] in [0,1], ``target`` float32 [H,W],
        ``mask`` bool [H,W], optionally ``intrinsics`` float [3,3] in pixels."""
        raise NotImplementedError

    def sample_id(self, row: dict[str, str]) -> str:
        """Stable id: the first column's relative path without suffix, '/' -> '__'."""
        first = Path(row[self.columns[0]])
        return str(first.with_suffix("")).replace("/", "__")

    # --- the contract ----------------------------------------------------------------------

    def path(self, row: dict[str, str], column: str) -> Path:
        """Path of ``column`` in ``row`` under the root; ``PathEscapeError`` when the manifest's
        name would reach outside it (``..``, absolute, a symlink out; ``gp2.paths``), a
        ``SampleReadError`` when it names something other than a regular file (a FIFO or a
        device would block or never end a read)."""
        path = contained(self.root or Path("."), row[column], f"{self.name} {column}")
        check_regular_file(path)
        return path

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, index: int) -> Sample:
        return item_at(self, index)

    def get(
        self,
        index: int,
        rng: np.random.Generator,
        *,
        positions: Sequence[int] | None = None,
        supervisions: Sequence[str] | None = None,
    ) -> Sample:
        """Sample ``index`` with the transform's randomness drawn from ``rng``.

        ``positions`` (row positions) and ``supervisions`` (one per position) serve a subset
        of the rows, each as its own supervision (``UtsRatioSplit``); ``index`` then counts in
        the subset, and so does skipping an unreadable sample.
        """
        positions = range(len(self.rows)) if positions is None else positions
        num_skipped = 0
        while True:
            at = (index + num_skipped) % len(positions)
            wanted = self.served_supervision if supervisions is None else supervisions[at]
            try:
                sample = self._load(positions[at], wanted)
                break
            except PathEscapeError:
                raise  # a hostile manifest is not bad data to skip
            except (SampleReadError, OSError, ValueError, KeyError) as err:
                named = _with_path(err, self, positions[at])
                if self.on_error == "raise" or num_skipped + 1 >= min(len(positions), 64):
                    raise named from err
                if self.skip_log is not None:
                    self.skip_log.record(self.name, *_path_and_reason(named))
                num_skipped += 1
        if self.transform is not None:
            sample = self.transform(sample, rng)
        sample["num_skipped"] = num_skipped
        return sample

    def _load(self, position: int, supervision: str) -> Sample:
        row = self.rows[position]
        raw = self.read(row)
        sample = to_sample(
            raw, self.target_kind, self.supervision, self.name, self.sample_id(row), self.gt_scale
        )
        conversion_rng = np.random.default_rng(stable_seed(self.name, self.seed, sample["id"]))
        return convert_supervision(sample, supervision, conversion_rng)

    # --- helpers ---------------------------------------------------------------------------

    def _load_rows(self, manifest: str | Path | None, check_files: bool) -> list[dict[str, str]]:
        path = resolve_manifest(self.name, self.split, self.root, manifest)
        parsed = read_manifest(path)
        missing = [c for c in self.columns if c not in parsed.columns]
        if missing:
            raise ValueError(f"{path}: manifest lacks columns {missing}; expected {self.columns}")
        lines = zip(parsed.line_numbers, parsed.rows, strict=True)
        for index, (line_no, row) in enumerate(lines, start=1):
            for column in self.path_columns or self.columns:
                if row[column]:
                    where = f"{path}:{line_no}: sample {index}"
                    self._check_row_path(row, column, where, check_files)
        return parsed.rows

    def _check_row_path(self, row: dict[str, str], column: str, where: str, exists: bool) -> None:
        """The containment rule on one manifest entry (resolved when ``exists`` asks for the
        file anyway), then that the file is there; errors name the manifest line."""
        try:
            if not (exists and self.root is not None):
                check_relative_name(row[column], f"{self.name} {column}")
                return
            file = contained(self.root, row[column], f"{self.name} {column}")
            check_regular_file(file)
        except PathEscapeError as err:
            raise PathEscapeError(f"{where}: {err}") from None
        except SampleReadError as err:
            raise SampleReadError(err.path, f"{where} ({column}): {err.reason}") from None
        except OSError as err:  # e.g. a name too long for the file system
            raise OSError(err.errno, f"{where} ({column}): {err.strerror}", str(file)) from None
        if not file.exists():
            raise FileNotFoundError(
                f"{where} ({column}): {file} is missing. Is the download complete? "
                f"Re-run make_manifest.py."
            )

    def _check_supervision(self, supervision: str | None) -> str:
        """The supervision to serve (a ``Supervision`` value); impossible conversions raise."""
        if supervision is None:
            return Supervision(self.supervision).value
        wanted = Supervision(supervision)
        if wanted != self.supervision and self.target_kind != TargetKind.DEPTH:
            raise ValueError(f"{self.name}: disparity targets cannot be converted to depth")
        if wanted == Supervision.METRIC and self.supervision != Supervision.METRIC:
            raise ValueError(f"{self.name}: {self.supervision} data cannot be served as metric")
        return wanted.value


class _Indexable(Protocol):
    name: str
    seed: int

    def __len__(self) -> int: ...

    def get(self, index: int, rng: np.random.Generator) -> Sample: ...


def item_at(dataset: _Indexable, index: int) -> Sample:
    """``dataset[index]``: the sample with the transform seeded by ``(name, seed, index)``."""
    # IndexError past the end keeps ``for sample in dataset`` finite.
    if not -len(dataset) <= index < len(dataset):
        raise IndexError(f"{dataset.name}: index {index} out of range for {len(dataset)} samples")
    index %= len(dataset)
    return dataset.get(index, np.random.default_rng(stable_seed(dataset.name, dataset.seed, index)))


def _with_path(err: Exception, dataset: DepthDataset, position: int) -> Exception:
    if isinstance(err, SampleReadError):
        return err
    row = dataset.rows[position]
    try:
        where: Path | str = dataset.path(row, dataset.columns[0])
    except PathEscapeError:
        where = row[dataset.columns[0]]
    return SampleReadError(where, f"{type(err).__name__}: {err}")


def _path_and_reason(err: Exception) -> tuple[str, str]:
    path = getattr(err, "path", None)
    reason = getattr(err, "reason", None)
    return (str(path) if path is not None else "?"), str(reason if reason is not None else err)


def to_sample(
    raw: RawSample,
    target_kind: str,
    supervision: str,
    dataset: str,
    sample_id: str,
    gt_scale: int = 1,
) -> Sample:
    """Numpy arrays from ``read`` -> the torch sample contract, invalid targets masked.

    The target must lie on the image's grid, coarsened ``gt_scale`` times
    (``gp2.structures.gt_grid_fits``); a sample with ``gt_scale > 1`` records it."""
    image = np.asarray(raw["image"], dtype=np.float32)
    target = np.asarray(raw["target"], dtype=np.float32)
    mask = np.asarray(raw.get("mask", np.ones(target.shape, bool)), dtype=bool)
    if image.ndim != 3 or image.shape[2] != 3 or target.ndim != 2 or mask.shape != target.shape:
        raise ValueError(f"image {image.shape}, target {target.shape}, mask {mask.shape}")
    if not gt_grid_fits(image.shape[:2], target.shape, gt_scale):
        grid = "" if gt_scale == 1 else f" / {gt_scale}"
        raise ValueError(f"image {image.shape[:2]}{grid} and target {target.shape} do not match")
    mask = mask & np.isfinite(target)
    if target_kind == TargetKind.DEPTH:
        mask &= target > 0
    target = zero_invalid(target, mask)
    sample: Sample = {
        "image": torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1))),
        "target": torch.from_numpy(target)[None],
        "mask": torch.from_numpy(mask)[None],
        "target_kind": TargetKind(target_kind).value,
        "supervision": Supervision(supervision).value,
        "dataset": dataset,
        "id": sample_id,
    }
    if gt_scale != 1:
        sample["gt_scale"] = int(gt_scale)
    if raw.get("intrinsics") is not None:
        sample["intrinsics"] = torch.as_tensor(np.asarray(raw["intrinsics"]), dtype=torch.float32)
    for key, value in raw.items():
        if key not in ("image", "target", "mask", "intrinsics"):
            sample[key] = torch.from_numpy(value) if isinstance(value, np.ndarray) else value
    return sample


def zero_invalid(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``np.where(mask, values, 0.0)`` for float32 ``values``, bit for bit, as a new array.

    The float's bit pattern times 0 or 1 keeps a valid value exactly and gives +0.0 elsewhere
    (NaN, inf and -0.0 included), in one pass: numpy's ``where`` with a bool mask takes about
    5x as long, the largest cost of building a sample after the decode (README "Data loading
    speed per dataset shape").
    """
    if values.dtype != np.float32 or mask.dtype != np.bool_:
        raise ValueError(f"zero_invalid needs float32 values and a bool mask, got {values.dtype}")
    return np.multiply(values.view(np.uint32), mask, dtype=np.uint32).view(np.float32)


def convert_supervision(sample: Sample, supervision: str, rng: np.random.Generator) -> Sample:
    """Serve a depth sample as ``uts`` (depth x random scale) or ``utss`` (``a/d + b``).

    The random factors are what an up-to-scale or an uncalibrated-stereo dataset leaves
    unknown: scale ``s`` and ``a`` log-uniform in [0.1, 10], shift ``b`` uniform in
    [0, 1] x the median of ``a/d``.
    """
    native = sample["supervision"]
    if supervision in (native, Supervision.METRIC):
        return sample
    target, mask = sample["target"], sample["mask"]
    if supervision == Supervision.UTS:
        scale = float(np.exp(rng.uniform(np.log(0.1), np.log(10.0))))
        sample["target"] = torch.where(mask, target * scale, torch.zeros_like(target))
    elif supervision == Supervision.UTSS:
        if sample["target_kind"] != TargetKind.DEPTH:
            return sample
        a = float(np.exp(rng.uniform(np.log(0.1), np.log(10.0))))
        # eps=0: the mask already holds only depths > 0 (to_sample), none is dropped here.
        disparity = depth_to_disparity(target, mask, eps=0.0, scale=a)
        median = float(disparity[mask].median()) if bool(mask.any()) else 0.0
        b = float(rng.uniform(0.0, 1.0)) * median
        sample["target"] = torch.where(mask, disparity + b, torch.zeros_like(target))
        sample["target_kind"] = TargetKind.DISPARITY.value
    sample["supervision"] = Supervision(supervision).value
    return sample
