"""Depth for image files (``scripts/predict.py``): find the inputs, plan every output before
anything is written, decode and run one batch at a time, write each file atomically and keep
``OUT/index.json`` current after every image (docs/design.md §5).

An input ``IN/a/x.jpg`` (below the input folder ``IN``) gives, under ``OUT``, files named after
the input *with its extension*, so that ``x.jpg`` and ``x.png``, or ``scan.1.png`` and
``scan.2.png``, never share one: ``a/x.jpg.npy`` (float32 ``[H,W]`` in the chosen space),
``a/x.jpg.png`` (the same map as a 16-bit PNG), ``a/x.jpg_vis.png`` (image | depth | colour
bar) and, with a camera, ``a/x.jpg.ply``. Nothing is written over an input image, outside
``OUT``, or over a file of ``OUT`` that ``index.json`` does not list as a prediction of the same
image; an ``OUT`` inside a folder the inputs are searched in is refused. An image that cannot be
read (or run) is named and skipped; the others are all written.
"""

from __future__ import annotations

import argparse
import glob
import json
import math
import os
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from gp2.data.adapters.taskonomy import intrinsics_from_fov
from gp2.data.io import read_image_rgb
from gp2.errors import PathEscapeError, SampleReadError, SkippedInputsError
from gp2.evaluation.pointcloud import depth_to_points, write_ply
from gp2.evaluation.report import prediction_picture, write_png
from gp2.fileio import atomic_path, write_bytes_atomic, write_json
from gp2.geometry import log_depth_to_depth, log_depth_to_disparity
from gp2.models.inference import DEFAULT_MAX_PIXELS, predict
from gp2.models.io import DEFAULT_SHORT_SIDE
from gp2.models.pcm import PCM
from gp2.provenance import provenance, sha256_file
from gp2.structures import PredictionSpace

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"}
INDEX_NAME = "index.json"
INDEX_FORMAT = "gp2-predictions-2"
VIS_QUANTILES = (1.0, 99.0)  # per cent, of depth: the colour range of _vis.png
VIS_LABEL = "depth (up to scale)"
PNG_LEVELS = 65535
# Output kind -> what is appended to the input's name.
OUTPUT_SUFFIXES = {"npy": ".npy", "png16": ".png", "vis": "_vis.png", "ply": ".ply"}
AUTO = "auto"
UTSS_NOTE = "a model trained on UTSS data alone is right only up to scale and shift in disparity"
MEANINGS = {
    PredictionSpace.DEPTH: f"depth, up to one unknown scale per image ({UTSS_NOTE})",
    PredictionSpace.DISPARITY: f"disparity = 1 / depth, up to one unknown scale per image "
    f"({UTSS_NOTE})",
    PredictionSpace.LOG_DEPTH: "log depth, up to one unknown additive constant per image (the "
    "log of depth's unknown scale)",
    PredictionSpace.LOG_DISPARITY: "log disparity = -log depth, up to one unknown additive "
    "constant per image",
}
ABOUT = {
    "images": "one entry per input, keyed by its path below the input folder",
    "space, meaning": "what the .npy and the 16-bit .png hold, and up to what",
    "png_min, png_max": "the 16-bit PNG's linear mapping, in the entry's space: value = "
    "png_min + png / 65535 * (png_max - png_min)",
    "focal_px, focal_source": "focal length (pixels of the image) of the .ply, and where it came "
    "from: fov (--fov), focal (--focal) or pcm (--focal auto)",
    "shift": "pcm only: the depth shift the point-cloud module recovered (the .ply is shifted)",
    "complete": "false while an image's files are being written (a run stopped there)",
    "runs": "what wrote the entries (an entry's run is an index into this list)",
}


# --- arguments ---------------------------------------------------------------------------------


def fov_degrees(text: str) -> float:
    """``--fov``: a horizontal field of view, finite and strictly between 0 and 180 degrees."""
    value = _number(text, "a field of view")
    if not 0.0 < value < 180.0:
        raise argparse.ArgumentTypeError(f"a field of view must be in (0, 180) degrees, got {text}")
    return value


def focal_pixels(text: str) -> float | str:
    """``--focal``: a focal length in pixels, finite and > 0, or ``auto``."""
    if text == AUTO:
        return AUTO
    value = _number(text, "a focal length (pixels) or 'auto'")
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f"a focal length must be > 0 pixels, got {text}")
    return value


def _number(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text[:40]!r} is not {what}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{what} must be finite, got {text[:40]}")
    return value


# --- inputs and output paths -------------------------------------------------------------------


@dataclass(frozen=True)
class Inputs:
    """The images ``spec`` names (absolute, sorted), the folder their outputs are named
    relative to, and the folders the spec searches (``(folder, recursively)``)."""

    spec: str
    images: list[Path]
    base: Path
    searched: list[tuple[Path, bool]]


def find_inputs(spec: str) -> Inputs:
    """The images of ``spec``: one image, a folder (searched recursively) or a glob (``**``
    recursive). A glob's outputs keep the path below its fixed folder (before the first
    wildcard), or below the folder all its matches share where a ``..`` leads out of it."""
    path = Path(spec)
    if path.is_file():
        image = _absolute(path)
        return Inputs(spec, [image], image.parent, [(image.parent, False)])
    if path.is_dir():
        folder = _absolute(path)
        found = sorted(p for p in folder.rglob("*") if _is_image(p))
        return Inputs(spec, found, folder, [(folder, True)])
    found = sorted({_absolute(p) for p in glob.glob(spec, recursive=True) if _is_image(Path(p))})
    fixed = re.split(r"[*?\[]", spec, maxsplit=1)[0]
    prefix = _absolute(fixed if fixed.endswith(("/", os.sep)) else Path(fixed or ".").parent)
    base = Path(os.path.commonpath([prefix, *(p.parent for p in found)]))
    if "**" in spec:
        return Inputs(spec, found, base, [(base, True)])
    return Inputs(spec, found, base, sorted({(p.parent, False) for p in found}))


def _absolute(path: str | Path) -> Path:
    """``path`` made absolute with ``.`` and ``..`` resolved by name (links are kept)."""
    return Path(os.path.normpath(os.path.abspath(path)))


def _is_image(path: Path) -> bool:
    return path.suffix.lower() in IMAGE_SUFFIXES and path.is_file()


@dataclass(frozen=True)
class Planned:
    """One input and where its outputs go: ``stem`` + :data:`OUTPUT_SUFFIXES`."""

    source: Path
    key: str  # the input's path below the input folder, POSIX: its index.json key
    stem: Path

    def path(self, kind: str) -> Path:
        return self.stem.with_name(self.stem.name + OUTPUT_SUFFIXES[kind])


def plan_outputs(inputs: Inputs, out: str | Path, kinds: list[str]) -> list[Planned]:
    """Every input's output paths under ``out``, checked before anything is written: ``out``
    is not (inside) a folder the inputs are searched in, no output leaves ``out``, two inputs
    never share outputs (not even on a case-insensitive disk) and no output is an input. No
    image at all is a ``FileNotFoundError``."""
    if not inputs.images:
        raise FileNotFoundError(
            f"no images found at {inputs.spec[:200]!r} (suffixes {sorted(IMAGE_SUFFIXES)}); "
            f"give an image, a folder or a quoted glob"
        )
    out = _absolute(out)
    for folder, recursive in inputs.searched:
        inside = recursive and out.resolve().is_relative_to(folder.resolve())
        if inside or out.resolve() == folder.resolve():
            where = "is inside" if out.resolve() != folder.resolve() else "is"
            raise ValueError(
                f"--out {out} {where} the input folder {folder}: predictions would mix with the "
                f"images (and a rerun would read them as inputs); pick an --out outside it"
            )
    planned, seen = [], {}
    for image in inputs.images:
        stem = _absolute(out / image.relative_to(inputs.base))
        if not stem.is_relative_to(out) or stem == out:
            raise PathEscapeError(
                f"the outputs of {image} would land at {stem}, outside --out {out}"
            )
        item = Planned(image, stem.relative_to(out).as_posix(), stem)
        other = seen.setdefault(item.key.casefold(), item)
        if other is not item:
            raise ValueError(
                f"{other.source} and {image} would write the same outputs {stem}* on a "
                f"case-insensitive disk; rename one of them"
            )
        planned.append(item)
    sources = {item.source.resolve() for item in planned}
    for item in planned:
        for kind in kinds:
            if item.path(kind).resolve() in sources:
                raise ValueError(
                    f"the output {item.path(kind)} would replace an input image; pick another --out"
                )
    return planned


# --- the index ---------------------------------------------------------------------------------


class PredictionIndex:
    """``OUT/index.json``: what every output file holds, merged across runs into one ``OUT``
    and rewritten atomically after each change, so that it always describes the files there."""

    def __init__(self, out: str | Path) -> None:
        self.out = _absolute(out)
        self.path = self.out / INDEX_NAME
        found = self._read() if self.path.exists() else {"runs": [], "images": {}}
        self.data = {"format": INDEX_FORMAT, "about": ABOUT, "runs": found["runs"],
                     "images": found["images"]}  # fmt: skip
        self.run_id: int | None = None

    def _read(self) -> dict[str, Any]:
        keep = "it is kept as it is: move it away or pick another --out"
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise ValueError(
                f"{self.path} cannot be read as JSON ({str(err)[:80]}); {keep}"
            ) from None
        if not (
            isinstance(data, dict)
            and data.get("format") == INDEX_FORMAT
            and isinstance(data.get("runs"), list)
            and isinstance(data.get("images"), dict)
        ):
            raise ValueError(f"{self.path} is not a gp2 prediction index ({INDEX_FORMAT}); {keep}")
        return data

    def state_dict(self) -> dict[str, Any]:
        return self.data

    def check_free(self, planned: list[Planned], kinds: list[str]) -> None:
        """Refuse (one line) when an output would replace a file the index does not list as a
        prediction of that same image: another image's prediction, or a file not ours."""
        for item in planned:
            entry = self.data["images"].get(item.key)
            if entry is not None and entry.get("source") != str(item.source):
                raise ValueError(
                    f"{item.stem}.* hold the prediction of {str(entry.get('source'))[:200]} "
                    f"(see {self.path}), not of {item.source}; pick another --out"
                )
            ours = set((entry or {}).get("files", {}).values())
            for kind in kinds:
                path = item.path(kind)
                if os.path.lexists(path) and self._name(path) not in ours:
                    raise ValueError(
                        f"{path} exists and {self.path} does not list it as a prediction of "
                        f"{item.source}; it is kept: move it away or pick another --out"
                    )

    def start_run(self, record: dict[str, Any]) -> None:
        self.data["runs"].append(record)
        self.run_id = len(self.data["runs"]) - 1
        self.write()

    @property
    def run(self) -> dict[str, Any]:
        return self.data["runs"][self.run_id]

    def begin(self, item: Planned, kinds: list[str]) -> None:
        """Record ``item``'s files as being written (so a stopped run still owns them) and
        remove the files an earlier prediction of it left that this run does not rewrite."""
        files = {kind: self._name(item.path(kind)) for kind in kinds}
        previous = self.data["images"].get(item.key) or {}
        for name in set(previous.get("files", {}).values()) - set(files.values()):
            stale = _absolute(self.out / str(name))
            if stale.is_relative_to(self.out):  # an edited index never reaches outside OUT
                stale.unlink(missing_ok=True)
        self.data["images"][item.key] = {
            "source": str(item.source), "run": self.run_id, "files": files, "complete": False,
        }  # fmt: skip
        self.write()

    def finish(self, item: Planned, entry: dict[str, Any]) -> None:
        self.data["images"][item.key].update(entry, complete=True)
        self.write()

    def skip(self, item: Planned, reason: str) -> None:
        self.run.setdefault("skipped", []).append({"source": str(item.source), "reason": reason})
        self.write()

    def write(self) -> None:
        write_json(self.path, self.data)

    def _name(self, path: Path) -> str:
        return path.relative_to(self.out).as_posix()


def run_record(
    model: nn.Module, model_file: str | Path, settings: PredictSettings, why: str
) -> dict[str, Any]:
    """What a run into ``OUT`` used: code and packages, the model file (sha256), settings."""
    return {
        "provenance": provenance(),
        "model_file": str(_absolute(model_file)),
        "model_file_sha256": sha256_file(model_file),
        "model_config": dict(getattr(model, "config", {}) or {}),
        "space": settings.space.value,
        "short_side": settings.short_side,
        "short_side_source": why,
        "max_pixels": settings.max_pixels,
        "too_large": settings.too_large,
        "camera": {"fov_deg": settings.fov_deg, "focal_px": settings.focal_px},
    }


# --- predicting and writing --------------------------------------------------------------------


@dataclass(frozen=True)
class PredictSettings:
    """How :func:`predict_files` runs and writes: the saved map's space, the network's shorter
    side (pixels), images per forward pass, the network-size cap (``predict``'s ``max_pixels``
    and ``too_large``) and the camera of the point cloud: a horizontal FoV (degrees), a focal
    length (pixels of the image, or ``"auto"``: the PCM's), or neither (no PLY)."""

    space: PredictionSpace = PredictionSpace.DEPTH
    short_side: int = DEFAULT_SHORT_SIDE
    batch_size: int = 4
    max_pixels: int | None = DEFAULT_MAX_PIXELS
    too_large: str = "refuse"
    fov_deg: float | None = None
    focal_px: float | str | None = None

    @property
    def kinds(self) -> list[str]:
        camera = self.fov_deg is not None or self.focal_px is not None
        return [kind for kind in OUTPUT_SUFFIXES if kind != "ply" or camera]


@dataclass
class PredictReport:
    """Which inputs were written and which skipped (``"path: reason"``)."""

    written: list[Path] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)

    def raise_if_skipped(self) -> None:
        """A :class:`~gp2.errors.SkippedInputsError` (one line, exit 6) naming the skipped."""
        if self.skipped:
            total = len(self.written) + len(self.skipped)
            fix = "The others are written; fix or remove these and run again"
            raise SkippedInputsError("images", self.skipped, total, fix)


def iter_batches(
    planned: list[Planned],
    batch_size: int,
    on_bad: Callable[[Planned, str], None],
    read: Callable[[Path], np.ndarray] = read_image_rgb,
) -> Iterator[list[tuple[Planned, np.ndarray]]]:
    """Consecutive readable images of one resolution, up to ``batch_size`` per batch, each
    decoded only when its batch is being filled: memory holds one batch, whatever the number of
    inputs. An unreadable image goes to ``on_bad(item, reason)`` and is left out."""
    batch: list[tuple[Planned, np.ndarray]] = []
    for item in planned:
        try:
            image = read(item.source)
        except SampleReadError as err:
            on_bad(item, err.reason)
            continue
        except OSError as err:
            on_bad(item, str(err))
            continue
        if batch and image.shape != batch[0][1].shape:
            yield batch
            batch = []
        batch.append((item, image))
        if len(batch) == batch_size:
            yield batch
            batch = []
    if batch:
        yield batch


def predict_files(
    model: nn.Module,
    planned: list[Planned],
    index: PredictionIndex,
    settings: PredictSettings,
    pcm: PCM | None = None,
    progress: bool = True,
) -> PredictReport:
    """Predict and write every planned image (its files, then its index entry), batch by batch.
    ``index`` has a started run (:meth:`PredictionIndex.start_run`)."""
    report = PredictReport()

    def skip(item: Planned, reason: str) -> None:
        report.skipped.append(f"{item.source}: {reason}")
        index.skip(item, reason)
        bar.update(1)
        bar.set_postfix(skipped=len(report.skipped))

    with tqdm(total=len(planned), unit="img", disable=not progress) as bar:
        for group in iter_batches(planned, settings.batch_size, skip):
            try:
                log_depth = _forward(model, [image for _, image in group], settings)
            except ValueError as err:  # the network-size cap: every image of this size
                for item, _ in group:
                    skip(item, str(err))
                continue
            for (item, image), prediction in zip(group, log_depth):
                if not np.isfinite(prediction).all():
                    skip(item, "the model predicted NaN or inf values")
                    continue
                index.begin(item, settings.kinds)
                index.finish(item, write_outputs(item, image, prediction, settings, pcm))
                report.written.append(item.source)
                bar.update(1)
            del group, log_depth  # before the next batch is decoded
    return report


def _forward(model: nn.Module, images: list[np.ndarray], settings: PredictSettings) -> np.ndarray:
    """Log-depth ``[B,H,W]`` of same-size RGB images ``[H,W,3]`` in [0,1]."""
    stacked = torch.from_numpy(np.stack([image.transpose(2, 0, 1) for image in images]))
    out = predict(
        model, stacked, short_side=settings.short_side, max_pixels=settings.max_pixels,
        too_large=settings.too_large,
    )  # fmt: skip
    return out["log_depth"][:, 0].numpy()


def in_space(log_depth: np.ndarray, space: PredictionSpace) -> np.ndarray:
    """The prediction (log-depth, up to a shift) in ``space``, float32."""
    values = torch.from_numpy(np.asarray(log_depth, np.float32))
    converted = {
        PredictionSpace.LOG_DEPTH: values,
        PredictionSpace.DEPTH: log_depth_to_depth(values),
        PredictionSpace.DISPARITY: log_depth_to_disparity(values),
        PredictionSpace.LOG_DISPARITY: -values,
    }[PredictionSpace(space)]
    return converted.numpy().astype(np.float32)


def write_outputs(
    item: Planned,
    image: np.ndarray,
    log_depth: np.ndarray,
    settings: PredictSettings,
    pcm: PCM | None = None,
) -> dict[str, Any]:
    """Every file of one image, each atomically; returns its index entry (what the files hold,
    the 16-bit PNG's mapping and, with a point cloud, its focal)."""
    values = in_space(log_depth, settings.space)
    with atomic_path(item.path("npy")) as tmp, open(tmp, "wb") as handle:
        np.save(handle, values)
    low, high = float(values.min()), float(values.max())
    levels = np.round((values - low) / max(high - low, 1e-12) * PNG_LEVELS).astype(np.uint16)
    write_bytes_atomic(item.path("png16"), _png_bytes(levels, item.path("png16")))
    depth = np.exp(log_depth.astype(np.float64))
    vmin, vmax = (float(np.percentile(depth, q)) for q in VIS_QUANTILES)
    write_png(item.path("vis"), prediction_picture(image, depth, vmin, vmax, VIS_LABEL))
    entry: dict[str, Any] = {
        "space": settings.space.value, "meaning": MEANINGS[settings.space],
        "size": list(values.shape), "png_min": low, "png_max": high,
    }  # fmt: skip
    if "ply" in settings.kinds:
        entry.update(_write_cloud(item.path("ply"), image, log_depth, settings, pcm))
    return entry


def _png_bytes(levels: np.ndarray, path: Path) -> bytes:
    ok, data = cv2.imencode(".png", levels)
    if not ok:
        raise ValueError(f"cannot encode {path} as a 16-bit PNG")
    return data.tobytes()


def _write_cloud(
    path: Path, image: np.ndarray, log_depth: np.ndarray, settings: PredictSettings, pcm: PCM | None
) -> dict[str, Any]:
    """The coloured point cloud at ``path``; its focal (pixels), that focal's source and, from
    the PCM, the depth shift it applied."""
    height, width = log_depth.shape
    depth, extra = np.exp(log_depth), {}
    if settings.fov_deg is not None:
        fov, source = math.radians(settings.fov_deg), "fov"
    else:
        focal, source = settings.focal_px, "focal"
        if focal == AUTO:
            if pcm is None:
                raise ValueError("--focal auto needs a PCM (--pcm-checkpoint)")
            recovered = recover_camera(pcm, log_depth)
            depth, focal, source = recovered["depth"], recovered["focal_px"], "pcm"
            extra["shift"] = recovered["shift"]
        fov = 2.0 * math.atan(width / (2.0 * focal))
    intrinsics = intrinsics_from_fov(fov, width, height)
    points, colors = depth_to_points(depth, intrinsics, depth > 0, image)
    write_ply(path, points, colors)
    return {"focal_px": float(intrinsics[0, 0]), "focal_source": source, **extra}


def recover_camera(pcm: PCM, log_depth: np.ndarray) -> dict[str, Any]:
    """The PCM chain on one prediction ``[H,W]``: ``depth`` (shift-corrected, up to scale),
    ``focal_px`` (pixels of this map) and ``shift``."""
    depth = log_depth_to_depth(torch.from_numpy(log_depth.astype(np.float32)))[None, None]
    with torch.no_grad():
        out = pcm.recover(depth)
    return {
        "depth": out["depth"][0, 0].numpy(),
        "focal_px": float(out["focal_px"][0]),
        "shift": float(out["shift"][0]),
    }
