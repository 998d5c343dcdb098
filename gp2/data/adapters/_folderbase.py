"""Folders of one's own data (docs/design.md §4): the layout, its declaration and the reading
that the ``depth_folder``, ``disparity_folder`` and ``stereo_folder`` adapters share.

A folder dataset is one folder, one split (``train``; a second split is a second folder)::

    <root>/dataset.yaml                  what the folder holds (below), required
    <root>/<images>/<name>.<jpg|jpeg|png>  the images: ``images/`` (stereo: ``left/``)
    <root>/<maps>/<name>.<suffix>        one file per image under the same name: ``depth/``,
                                         ``disparity/`` (stereo: ``right/``)
    <root>/masks/<name>.png              optional: 8 or 16 bit, non-zero = valid
    <root>/intrinsics.txt                optional: one K for every image, or
    <root>/intrinsics/<name>.txt         optional: one K per image

``<name>`` may hold subfolders (``scene1/0001``); the sample id is ``<name>`` with '/' -> '__'.
A K file holds the 3x3 pinhole matrix in pixels of the stored image, three rows of three
numbers (``fx 0 cx`` / ``0 fy cy`` / ``0 0 1``, pixel centres at integer coordinates, §2).
The scan (``make_manifest.py``) refuses, in one line naming the file and the fix: an image
without its map (or a map, mask or K without its image), two files for one name, a file of
another suffix, a ``masks/`` or ``intrinsics/`` folder that lacks an image's file; then it reads
every sample once, so that a map of another size than its image, a depth PNG that is not
16-bit or an unknown unit fails there rather than in training.

``dataset.yaml`` is strict (an unknown key is an error naming the closest one)::

    kind: depth                 depth | disparity | stereo: the adapter the folder is for
    supervision: metric         depth folders: metric (metres once the unit is applied) or
                                uts (up to one unknown scale); the others are always utss
    unit: mm                    depth folders: what one stored value is: m, dm, cm, mm or
                                1/N m (N values per metre, e.g. 1/5000 m as in TUM's PNGs);
                                required for metric, optional for uts
    invalid_value: 65535        optional (depth, disparity): a stored value that marks a hole
    stereo: {num_disparities: 64}       stereo folders: settings of
                                        gp2.data.stereo.disparity_from_stereo
    filter: {min_valid_fraction: 0.8}   stereo folders: settings of gp2.data.stereo.keep_image
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import inspect
import json
import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
import yaml
from tqdm import tqdm

from gp2.config import section_from_dict
from gp2.data.adapters.kenburns3d import read_exr_depth
from gp2.data.adapters.redweb import read_gray_map
from gp2.data.base import DepthDataset, RawSample
from gp2.data.io import (
    full_size,
    plan_reduction,
    read_image_rgb,
    read_npy,
    read_pfm,
    read_png_uint16,
)
from gp2.data.shards import ItemResult, kept_rows, note_counts
from gp2.data.stereo import disparity_from_stereo, keep_image
from gp2.data.transforms import reduce_maps
from gp2.errors import ConfigError, SampleReadError
from gp2.paths import contained
from gp2.structures import Supervision

DECLARATION = "dataset.yaml"
MAX_DECLARATION_BYTES = 64 * 1024
SPLIT = "train"
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
MAP_SUFFIXES = (".png", ".npy", ".pfm", ".exr")
VALUES_PER_METRE = {"m": 1.0, "dm": 10.0, "cm": 100.0, "mm": 1000.0}
PER_METRE = re.compile(r"1/(\d+(?:\.\d*)?)\s*m")
EXAMPLES = {
    "depth": "kind: depth, supervision: metric, unit: mm",
    "disparity": "kind: disparity",
    "stereo": "kind: stereo",
}


@dataclasses.dataclass(frozen=True, kw_only=True)
class Declaration:
    """What a folder's ``dataset.yaml`` says (module docstring)."""

    kind: Literal["depth", "disparity", "stereo"]
    supervision: Literal["metric", "uts", "utss"] | None = None
    unit: str | None = None
    invalid_value: float | None = None
    stereo: dict[str, Any] = dataclasses.field(default_factory=dict)
    filter: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def served_supervision(self) -> str:
        """The folder's native supervision (disparity and stereo folders: utss)."""
        return Supervision(self.supervision or Supervision.UTSS).value

    @property
    def values_per_metre(self) -> float:
        """Stored depth values per metre (1 for a uts folder without a unit)."""
        return 1.0 if self.unit is None else values_per_metre(self.unit, DECLARATION)

    def key(self) -> str:
        """A short hash of everything declared: scans keyed by it restart when it changes."""
        text = json.dumps(dataclasses.asdict(self), sort_keys=True, default=str)
        return hashlib.sha1(text.encode()).hexdigest()[:12]


def values_per_metre(unit: str, where: str | Path) -> float:
    """Stored values per metre of ``unit`` (``m``, ``dm``, ``cm``, ``mm``, ``1/N m``); an
    unknown unit is a :class:`ConfigError` naming ``where`` and the units there are."""
    text = str(unit).strip()
    if text in VALUES_PER_METRE:
        return VALUES_PER_METRE[text]
    match = PER_METRE.fullmatch(text)
    if match and float(match.group(1)) > 0:
        return float(match.group(1))
    raise ConfigError(
        f"{where}: unit {text[:40]!r} is unknown; write what one stored value is: m, dm, cm, "
        f"mm or 1/N m (N values per metre, e.g. 1/5000 m for TUM-style PNGs)"
    )


def load_declaration(root: Path, kind: str) -> Declaration:
    """The ``dataset.yaml`` of ``root``, checked for a ``kind`` folder; errors name the file."""
    path = Path(root) / DECLARATION
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} is missing: a {kind} folder declares what it holds there, e.g. "
            f'{{{EXAMPLES[kind]}}} (README "Train on your own data")'
        )
    if path.stat().st_size > MAX_DECLARATION_BYTES:
        raise ConfigError(f"{path}: larger than {MAX_DECLARATION_BYTES} bytes; it holds a few keys")
    try:
        tree = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path}: not valid YAML: {' '.join(str(err).split())[:200]}") from None
    try:
        declaration = section_from_dict({} if tree is None else tree, Declaration, "")
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None
    _check_declaration(declaration, kind, path)
    return declaration


def _check_declaration(declaration: Declaration, kind: str, path: Path) -> None:
    def refuse(message: str) -> None:
        raise ConfigError(f"{path}: {message}")

    d = declaration
    if d.kind != kind:
        refuse(f"kind: {d.kind} is no {kind} folder; name it {d.kind}_folder in the config")
    if kind == "depth":
        if d.supervision not in ("metric", "uts"):
            refuse("a depth folder needs supervision: metric (metres) or uts (up to scale)")
        if d.unit is None and d.supervision == "metric":
            refuse("metric depth needs the unit of its stored values: unit: m, cm, mm or 1/N m")
        if d.unit is not None:
            values_per_metre(d.unit, path)
    else:
        if d.supervision not in (None, "utss"):
            refuse(f"supervision: {d.supervision}: a {kind} folder is utss; remove the key")
        if d.unit is not None:
            refuse("unit: disparity is known up to scale and shift, it has none; remove the key")
    if kind == "stereo":
        if d.invalid_value is not None:
            refuse("invalid_value: the left-right check finds invalid pixels; remove the key")
        _check_settings(d.stereo, disparity_from_stereo, "stereo", path)
        _check_settings(d.filter, keep_image, "filter", path)
    elif d.stereo or d.filter:
        refuse("stereo: and filter: are settings of stereo folders; remove them")


def _check_settings(settings: dict[str, Any], function: Callable, key: str, path: Path) -> None:
    parameters = inspect.signature(function).parameters.values()
    known = [p.name for p in parameters if p.default is not inspect.Parameter.empty]
    for name in settings:
        if name not in known:
            close = difflib.get_close_matches(name, known, n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            raise ConfigError(
                f"{path}: {key}.{name[:40]} is no setting of {function.__name__}.{hint} "
                f"Settings: {', '.join(known)}"
            )


# --- the layout ----------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Part:
    """One folder of the layout: its manifest column, its subfolder, its files' suffixes,
    whether it must exist, and a single file under the root that may serve every image
    instead of the folder (``intrinsics.txt``)."""

    column: str
    folder: str
    suffixes: tuple[str, ...]
    what: str
    required: bool = True
    shared: str | None = None


IMAGES = Part("image", "images", IMAGE_SUFFIXES, "image")
MASKS = Part("mask", "masks", (".png",), "mask", required=False)
INTRINSICS = Part("intrinsics", "intrinsics", (".txt",), "K file", False, "intrinsics.txt")


def _files(root: Path, part: Part) -> dict[str, str]:
    """``name -> path relative to root`` of the files under ``root/part.folder`` (hidden files
    and folders left out); another suffix or two files for one name are errors."""
    folder = root / part.folder
    found: dict[str, str] = {}
    for path in sorted(folder.rglob("*")):
        relative = path.relative_to(folder)
        if any(p.startswith(".") for p in relative.parts) or not path.is_file():
            continue
        if path.suffix.lower() not in part.suffixes:
            raise ValueError(
                f"{path}: a {part.what} is {' or '.join(part.suffixes)}; convert the file "
                f"or move it out of {part.folder}/"
            )
        name = relative.with_suffix("").as_posix()
        if "\t" in name or "\n" in name:
            raise ValueError(f"{path!r}: a manifest name holds no tab or newline; rename it")
        if name in found:
            raise ValueError(
                f"{root / found[name]} and {path} are two {part.what}s of one name: keep one"
            )
        found[name] = (Path(part.folder) / relative).as_posix()
    return found


def _unmatched(
    root: Path, names: dict[str, str], found: dict[str, str], main: Part, part: Part
) -> None:
    """An image without its ``part`` file, or a ``part`` file without its image, refused."""
    missing = sorted(set(names) - set(found))
    orphans = sorted(set(found) - set(names))
    if missing:
        more = f" ({len(missing) - 1} more lack one)" if len(missing) > 1 else ""
        wanted = f"{part.folder}/{missing[0]}{'|'.join(part.suffixes)}"
        raise FileNotFoundError(
            f"{root / names[missing[0]]} has no {part.what} {wanted}: add it, or move the "
            f"{main.what} out of {main.folder}/{more}"
        )
    if orphans:
        more = f" ({len(orphans) - 1} more)" if len(orphans) > 1 else ""
        raise FileNotFoundError(
            f"{root / found[orphans[0]]} has no {main.what} {main.folder}/{orphans[0]}"
            f"{'|'.join(main.suffixes)}: add it, or remove the {part.what}{more}"
        )


def list_rows(root: Path, parts: tuple[Part, ...]) -> list[dict[str, str]]:
    """The manifest rows of a folder, sorted by name (``parts[0]`` is the images' folder); an
    optional part that is absent gives empty values."""
    root = Path(root)
    main, *others = parts
    if not (root / main.folder).is_dir():
        raise FileNotFoundError(f"{root / main.folder} does not exist: put the {main.what}s there")
    names = _files(root, main)
    if not names:
        raise FileNotFoundError(f"{root / main.folder} holds no {main.what} ({main.suffixes})")
    rows = {name: {main.column: path} for name, path in names.items()}
    for part in others:
        has_folder = (root / part.folder).is_dir()
        if part.shared and has_folder and (root / part.shared).is_file():
            raise ValueError(f"{root} holds {part.shared} and {part.folder}/: keep one of them")
        if not has_folder:
            if part.required:
                raise FileNotFoundError(
                    f"{root / part.folder} does not exist: put one {part.what} per image there, "
                    f"under the image's name"
                )
            shared = part.shared if part.shared and (root / part.shared).is_file() else ""
            for row in rows.values():
                row[part.column] = shared
            continue
        found = _files(root, part)
        _unmatched(root, names, found, main, part)
        for name, row in rows.items():
            row[part.column] = found[name]
    return [rows[name] for name in sorted(rows)]


# --- reading -------------------------------------------------------------------------------


def read_stored_map(path: Path, kind: str) -> np.ndarray:
    """A depth or disparity file's values as stored, ``[H,W]``: PNG (depth: 16-bit only;
    disparity: 8 or 16 bit), ``.npy``, ``.pfm``, ``.exr`` (first channel)."""
    suffix = path.suffix.lower()
    if suffix == ".png":
        return read_png_uint16(path) if kind == "depth" else read_gray_map(path)
    readers = {".npy": read_npy, ".pfm": read_pfm, ".exr": read_exr_depth}
    if suffix not in readers:
        raise SampleReadError(path, f"a map is one of {', '.join(MAP_SUFFIXES)}")
    values = readers[suffix](path)
    if values.ndim == 3 and values.shape[2] == 1:
        values = values[..., 0]
    if values.ndim != 2 or values.dtype.kind not in "fiu":
        raise SampleReadError(
            path, f"expected one [H,W] map of numbers, got {values.dtype} {values.shape}"
        )
    return values


def stored_to_target(
    stored: np.ndarray, path: Path, kind: str, declaration: Declaration
) -> tuple[np.ndarray, np.ndarray]:
    """``(target float32 [H,W], mask bool [H,W])`` of stored values: depth in metres (stored /
    values per metre); disparity as stored, PNGs divided by their dtype's maximum (any scale
    serves a UTSS loss); ``invalid_value`` masked."""
    mask = np.ones(stored.shape, bool)
    if declaration.invalid_value is not None:
        mask = stored != declaration.invalid_value
    if kind == "depth":
        target = stored.astype(np.float32) / np.float32(declaration.values_per_metre)
    elif path.suffix.lower() == ".png":
        target = stored.astype(np.float32) / np.float32(np.iinfo(stored.dtype).max)
    else:
        target = stored.astype(np.float32)
    return target, mask


def read_intrinsics(path: Path) -> np.ndarray:
    """A K file (three rows of three numbers, pixels) as float32 ``[3,3]``."""
    if not path.is_file():
        raise SampleReadError(path, "file does not exist")
    try:
        K = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except ValueError as err:
        raise SampleReadError(path, f"not a K file: {' '.join(str(err).split())[:120]}") from None
    pinhole = (
        K.shape == (3, 3)
        and np.isfinite(K).all()
        and K[0, 0] > 0
        and K[1, 1] > 0
        and K[1, 0] == 0
        and list(K[2]) == [0, 0, 1]
    )
    if not pinhole:
        raise SampleReadError(
            path, "expected a pinhole K in pixels, three rows: fx 0 cx / 0 fy cy / 0 0 1"
        )
    return K.astype(np.float32)


GRID_FIX = "save it on its image's pixel grid (the image's size)"


def check_grid(
    path: Path, shape: tuple[int, ...], image: Path, size: tuple[int, int], fix: str
) -> None:
    """``shape`` (a map read from ``path``) is the image's ``size``; else one line naming both."""
    if tuple(shape[:2]) != tuple(size):
        raise SampleReadError(
            path,
            f"{shape[0]}x{shape[1]} but its image {image.name} is {size[0]}x{size[1]}; {fix}",
        )


class FolderDataset(DepthDataset):
    """A folder in the layout of the module docstring; subclasses set ``kind``, ``parts`` (the
    images' part first, the map's second) and ``read_target``."""

    kind: ClassVar[str] = ""
    parts: ClassVar[tuple[Part, ...]] = ()
    target_fix: ClassVar[str] = GRID_FIX
    """What to do about a target of another size than its image."""

    def __init__(self, root: str | Path | None, split: str = SPLIT, **kwargs: Any) -> None:
        if root is None:
            raise ConfigError(f"{self.name} needs a root: the folder that holds {DECLARATION}")
        self.declaration = load_declaration(Path(root), self.kind)
        self.supervision = self.declaration.served_supervision  # the base checks it
        super().__init__(root, split, **kwargs)

    @classmethod
    def read_target(
        cls, root: Path, row: dict[str, str], declaration: Declaration, cache_dir: Path | None
    ) -> tuple[np.ndarray, np.ndarray, Path]:
        """``(target float32 [H,W], mask bool [H,W], the file they came from)`` of ``row``."""
        raise NotImplementedError

    @classmethod
    def read_row(
        cls, root: Path, row: dict[str, str], declaration: Declaration, cache_dir: Path | None
    ) -> RawSample:
        """One sample's arrays (``DepthDataset.read``), its maps checked against its image."""
        main = cls.parts[0]
        image_path = contained(root, row[main.column], f"{cls.name} {main.column}")
        reduction = plan_reduction(image_path)
        image = read_image_rgb(image_path, reduction)
        size = full_size(image, reduction)
        target, mask, source = cls.read_target(root, row, declaration, cache_dir)
        check_grid(source, target.shape, image_path, size, cls.target_fix)
        if row.get(MASKS.column):
            mask_path = contained(root, row[MASKS.column], f"{cls.name} mask")
            valid = read_gray_map(mask_path) != 0
            check_grid(mask_path, valid.shape, image_path, size, GRID_FIX)
            mask = mask & valid
        raw: RawSample = {"image": image, "target": target, "mask": mask}
        if row.get(INTRINSICS.column):
            raw["intrinsics"] = read_intrinsics(contained(root, row[INTRINSICS.column], "K"))
        return reduce_maps(raw, reduction, cls.target_kind)

    def read(self, row: dict[str, str]) -> RawSample:
        return self.read_row(self.root, row, self.declaration, getattr(self, "cache_dir", None))

    def sample_id(self, row: dict[str, str]) -> str:
        """``<name>`` (the image's path under its folder, no suffix) with '/' -> '__'."""
        main = self.parts[0]
        name = Path(row[main.column]).relative_to(main.folder).with_suffix("")
        return name.as_posix().replace("/", "__")

    # --- the scan (make_manifest.py): one item per sample, read once ---------------------------

    @classmethod
    def scan_items(cls, root: Path, split: str) -> list[str]:
        """Every sample's row values and the declaration's key, tab-separated, by name."""
        if split != SPLIT:
            raise ValueError(
                f"a {cls.name} is one split, {SPLIT!r}, got {split!r}: put another split in a "
                f"folder of its own (its own root)"
            )
        key = load_declaration(Path(root), cls.kind).key()
        rows = list_rows(Path(root), cls.parts)
        return ["\t".join([*(row[c] for c in cls.columns), key]) for row in rows]

    @classmethod
    def scan_settings(cls) -> dict[str, Any]:
        return {"check": f"{cls.name}: each sample read once; dataset.yaml's key in each item"}

    @classmethod
    def scan_item(cls, root: Path, split: str, item: str) -> ItemResult:
        """Read one sample (errors name its file); its row, or None and why it is left out."""
        *values, key = item.split("\t")
        declaration = load_declaration(Path(root), cls.kind)
        if declaration.key() != key:
            raise ValueError(f"{Path(root) / DECLARATION} changed during the scan: scan again")
        row = dict(zip(cls.columns, values, strict=True))
        return cls.check_row(Path(root), row, declaration)

    @classmethod
    def check_row(cls, root: Path, row: dict[str, str], declaration: Declaration) -> ItemResult:
        """Whether ``row`` goes into the manifest (every readable sample does)."""
        cls.read_row(root, row, declaration, None)
        return ItemResult(row, "kept")

    @classmethod
    def scan(cls, root: Path, split: str) -> list[dict[str, str]]:
        items = tqdm(cls.scan_items(root, split), desc=f"{cls.name}: reading", leave=False)
        results = [cls.scan_item(root, split, item) for item in items]
        dropped = {note: n for note, n in note_counts(results).items() if note != "kept"}
        if dropped:
            print(f"{cls.name}: kept {len(kept_rows(results))}; dropped {dropped}")
        return kept_rows(results)


class MapFolder(FolderDataset):
    """A folder whose second part holds the target maps (``depth/``, ``disparity/``)."""

    @classmethod
    def read_target(
        cls, root: Path, row: dict[str, str], declaration: Declaration, cache_dir: Path | None
    ) -> tuple[np.ndarray, np.ndarray, Path]:
        part = cls.parts[1]
        path = contained(root, row[part.column], f"{cls.name} {part.column}")
        stored = read_stored_map(path, cls.kind)
        target, mask = stored_to_target(stored, path, cls.kind, declaration)
        return target, mask, path


def cache_folder(root: Path, name: str) -> Path:
    """Where folder ``root`` keeps what adapter ``name`` computes from it: ``<root>/.gp2_cache/
    <name>``, or ``$GP2_CACHE_DIR/<name>/<folder name>-<hash of its resolved path>`` when that
    variable is set (two folders of one name never share a cache)."""
    if not os.environ.get("GP2_CACHE_DIR"):
        return Path(root) / ".gp2_cache" / name
    resolved = Path(root).resolve()
    digest = hashlib.sha1(str(resolved).encode()).hexdigest()[:12]
    return Path(os.environ["GP2_CACHE_DIR"]) / name / f"{resolved.name or 'root'}-{digest}"
