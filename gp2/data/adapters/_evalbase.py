"""What the evaluation adapters share: the metric-depth base, the completeness report, readers.

Every evaluation adapter (nyu, tum, sintel, eth3d, eth3d_raw, ibims1, stanford2d3ds; diw serves
an ordinal pair instead, see its module) serves metric depth in metres with the raw valid mask of
its dataset (finite, > 0, the dataset's own invalid markers and
masks). The protocol's cap and border crop are *not* applied here: the class attribute
``protocol`` names the row of the evaluator's protocol table that applies them.

A partial download must never be evaluated silently, so each adapter's ``survey`` lists both the
complete samples it finds and what is missing; :meth:`EvalDepthDataset.missing_report` turns that
into "found N of M, missing: ...", M being the length of the split's official id list
(``data_manifests/official/<dataset>_<split>.txt``) where the repository has one, else the split's
official count, else the size the download's own index declares (DIW's csv is its official list).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import numpy as np

from gp2.data.base import DepthDataset
from gp2.data.manifest import official_ids
from gp2.errors import SampleReadError
from gp2.structures import Supervision, TargetKind

T = TypeVar("T")
MAX_LISTED = 20  # missing items spelled out in a report's message


@dataclass
class Survey:
    """What an adapter found under a root: manifest rows of complete samples, and the gaps.

    ``expected``: the split's size where the download itself lists the split (DIW's csv), which
    then stands in for the official count."""

    rows: list[dict[str, str]] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    expected: int | None = None

    def add(self, paths: dict[str, Path], root: Path) -> None:
        """Record one sample: a row of paths relative to ``root`` if every file exists, else
        the absent files."""
        absent = [str(p) for p in paths.values() if not p.is_file()]
        if absent:
            self.missing += absent
        else:
            self.rows.append({k: relative(p, root) for k, p in paths.items()})


@dataclass(frozen=True)
class MissingReport:
    """Completeness of one split of a dataset as extracted under ``root``.

    ``found`` counts complete samples; ``expected`` is the split's official size (None when the
    dataset publishes none); ``missing`` names absent or unreadable files and samples.
    """

    dataset: str
    split: str
    root: Path
    found: int
    expected: int | None
    missing: tuple[str, ...]

    @property
    def complete(self) -> bool:
        """True when nothing is missing and the official count (if known) is reached."""
        return not self.missing and (self.expected is None or self.found == self.expected)

    def __str__(self) -> str:
        of = f" of {self.expected}" if self.expected is not None else ""
        text = f"{self.dataset}/{self.split} under {self.root}: found {self.found}{of} samples"
        if self.missing:
            listed = "; ".join(self.missing[:MAX_LISTED])
            more = len(self.missing) - MAX_LISTED
            text += f"; missing: {listed}" + (f" (and {more} more)" if more > 0 else "")
        return text

    def raise_if_incomplete(self) -> None:
        """``FileNotFoundError`` with the whole report unless the split is complete."""
        if not self.complete:
            raise FileNotFoundError(f"incomplete download: {self}")


class EvalDepthDataset(DepthDataset):
    """Base of the evaluation adapters: metric depth (m), split ``"test"`` = the protocol's set.

    Subclasses set ``name``, ``protocol``, ``columns``, ``expected_counts`` and implement
    ``read(row)``, ``row_id(row)`` and ``survey(root, split)``.
    """

    supervision: ClassVar[str] = Supervision.METRIC
    target_kind: ClassVar[str] = TargetKind.DEPTH
    protocol: ClassVar[str] = ""
    splits: ClassVar[tuple[str, ...]] = ("test",)

    @classmethod
    def check_split(cls, split: str) -> None:
        """``ValueError`` naming the known splits for an unknown ``split``."""
        if split not in cls.splits:
            raise ValueError(f"{cls.name}: unknown split {split!r}; known: {', '.join(cls.splits)}")

    @classmethod
    def row_id(cls, row: dict[str, str]) -> str:
        """The sample id of a manifest row (what official lists name); see ``sample_id``."""
        raise NotImplementedError

    def sample_id(self, row: dict[str, str]) -> str:
        return self.row_id(row)

    @classmethod
    def survey(cls, root: Path, split: str) -> Survey:
        """Complete samples (manifest rows) and missing files of ``split`` under ``root``."""
        raise NotImplementedError

    @classmethod
    def scan(cls, root: Path, split: str) -> list[dict[str, str]]:
        """Rows of the complete samples of ``split`` (used by scripts/make_manifest.py)."""
        return cls.survey(Path(root), split).rows

    @classmethod
    def missing_report(
        cls, root: str | Path, split: str = "test", official_dir: str | Path | None = None
    ) -> MissingReport:
        """Found vs expected samples of ``split`` under ``root``, and what is missing.

        Expected are the ids of the official list ``<official_dir>/<name>_<split>.txt``
        (default ``gp2.data.manifest.OFFICIAL_LIST_DIR``) when it exists, else the split's
        official count (``expected_counts``).
        """
        root = Path(root)
        if not root.is_dir():
            survey = Survey(missing=[f"{root} (the dataset root is not a folder)"])
        else:
            try:
                survey = cls.survey(root, split)
            except SampleReadError as err:  # e.g. a corrupt index file: report, don't crash
                survey = Survey(missing=[str(err)])
        missing = list(survey.missing)
        ids = official_ids(cls.name, split, official_dir)
        if ids is not None:
            present = {cls.row_id(row) for row in survey.rows}
            absent = [i for i in ids if i not in present]
            missing += [f"sample {i} (in the official list)" for i in absent]
            found = len(ids) - len(absent)
            return MissingReport(cls.name, split, root, found, len(ids), tuple(missing))
        expected = (
            survey.expected if survey.expected is not None else cls.expected_counts.get(split)
        )
        unaccounted = (expected or 0) - len(survey.rows)
        if unaccounted > 0 and not missing:
            missing.append(
                f"{unaccounted} samples the official split has but this download does not list"
            )
        return MissingReport(cls.name, split, root, len(survey.rows), expected, tuple(missing))


def pinhole(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """The 3x3 intrinsics matrix (pixels) of a pinhole camera, float32."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float32)


def relative(path: Path, root: Path) -> str:
    """``path`` relative to ``root`` with forward slashes, as manifests store it."""
    return path.relative_to(root).as_posix()


def guarded(path: Path, what: str, fn: Callable[[], T]) -> T:
    """Run a decoder of ``path``; any decoding failure becomes a ``SampleReadError`` naming it."""
    if not path.is_file():
        raise SampleReadError(path, "file does not exist")
    try:
        return fn()
    except SampleReadError:
        raise
    except (OSError, ValueError, KeyError, TypeError, IndexError, EOFError) as err:
        raise SampleReadError(path, f"cannot read {what} ({type(err).__name__}: {err})") from err


def read_exact(path: Path, num_bytes: int | None = None) -> bytes:
    """All bytes of ``path``; with ``num_bytes``, a size mismatch (truncation) is an error."""
    data = guarded(path, "bytes", path.read_bytes)
    if num_bytes is not None and len(data) != num_bytes:
        raise SampleReadError(
            path, f"{len(data)} bytes, expected {num_bytes} (truncated or not this format?)"
        )
    return data


def check_shape(path: Path, array: np.ndarray, shape: tuple[int, ...], what: str) -> np.ndarray:
    """``array`` if its shape is ``shape``, else a ``SampleReadError`` naming ``path``."""
    if tuple(array.shape) != tuple(shape):
        raise SampleReadError(path, f"{what} has shape {array.shape}, expected {shape}")
    return array


def uint8_rgb(path: Path, array: Any) -> np.ndarray:
    """A uint8 (or [0,1] float) RGB array ``[H,W,3]`` as float32 in [0,1]."""
    array = np.asarray(array)
    if array.ndim != 3 or array.shape[2] != 3:
        raise SampleReadError(path, f"RGB image has shape {array.shape}, expected (H, W, 3)")
    if array.dtype == np.uint8:
        return array.astype(np.float32) / 255.0
    array = array.astype(np.float32)
    top = float(np.nanmax(array)) if array.size else 0.0
    if top > 1.0 + 1e-3:
        if top > 255.0 + 1e-3:
            raise SampleReadError(path, f"RGB values up to {top}: neither [0,1] nor [0,255]")
        array = array / 255.0  # float images stored on the 0..255 scale
    return array.clip(0.0, 1.0)
