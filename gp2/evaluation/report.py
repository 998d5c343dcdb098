"""Results on disk and as tables: per-sample CSV, summary JSON, the paper's Markdown layout,
depth colormaps for side-by-side pictures and the trainer's image log. Every file is written
atomically (``gp2.fileio``)."""

from __future__ import annotations

import csv
import io
import json
import math
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from gp2 import tables
from gp2.evaluation.protocols import PROTOCOLS
from gp2.fileio import write_bytes_atomic, write_text_atomic
from gp2.structures import LEGACY_ALIGNMENTS, Alignment

# The paper's Table 1 columns, in its order (DIW where the official README puts it, between
# Sintel and ETH3D); other benchmarks follow, by name.
PAPER_DATASETS = ("tum", "nyu", "sintel", "diw", "eth3d", "ibims1")
# Column titles of the headline metrics (others: the metric's name).
METRIC_TITLES = {"delta1_err": "δ>1.25", "rel": "rel", "point_rmse": "pt-RMSE", "whdr": "WHDR"}
PARTIAL_MARK = "†"  # a table value from a split scored partially


def write_text(path: str | Path, text: str) -> Path:
    """``text`` to ``path`` atomically (temp file + rename), creating the folder."""
    path = Path(path)
    write_text_atomic(path, text)
    return path


def write_rows_csv(path: str | Path, rows: list[dict[str, Any]]) -> Path:
    """Per-sample rows as CSV, columns in the order of the first row."""
    buffer = io.StringIO()
    columns = list(rows[0]) if rows else ["id"]
    writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return write_text(Path(path), buffer.getvalue())


def read_summary(path: str | Path) -> dict[str, Any]:
    """The per-dataset results ``{dataset: result}`` of a ``summary.json`` written by
    scripts/eval.py (``path`` may be its folder); a file of the earlier flat layout (datasets at
    the top, no ``provenance``) reads the same."""
    path = Path(path)
    if path.is_dir():
        path = path / "summary.json"
    if not path.is_file():
        raise FileNotFoundError(f"no summary at {path}; expected the OUT folder of scripts/eval.py")
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(
            f"{path} is not JSON ({str(err)[:80]}); give an OUT folder of scripts/eval.py or "
            f"its summary.json"
        ) from None
    datasets = summary.get("datasets", summary) if isinstance(summary, dict) else None
    if not isinstance(datasets, dict) or not any(
        isinstance(result, dict) and "default_alignment" in result for result in datasets.values()
    ):
        raise ValueError(
            f"{path} is not a summary.json of scripts/eval.py (no dataset result in it); give "
            f"an OUT folder of scripts/eval.py or its summary.json"
        )
    return {name: _renamed_alignments(result, path) for name, result in datasets.items()}


def _renamed_alignments(result: Any, path: Path) -> Any:
    """A result written with the alignments' old names (``uts``, ``utss``) under the current
    ones, with one warning naming the file."""
    if not isinstance(result, dict) or not set(result) & set(LEGACY_ALIGNMENTS):
        return result
    warnings.warn(
        f"{path}: an older summary (alignments named uts/utss); read as scale/scale_shift",
        stacklevel=3,
    )
    renamed = {LEGACY_ALIGNMENTS.get(key, key): value for key, value in result.items()}
    if renamed.get("default_alignment") in LEGACY_ALIGNMENTS:
        renamed["default_alignment"] = LEGACY_ALIGNMENTS[renamed["default_alignment"]]
    return renamed


def headline_value(result: Mapping[str, Any], dataset: str, alignment: str) -> float | None:
    """The protocol's headline metric of one dataset's result under ``alignment``
    (``"default"``: the alignment the model's output space picks)."""
    if alignment == "default":
        alignment = result.get("default_alignment", Alignment.SCALE.value)
    headline = result.get("headline") or PROTOCOLS.get(dataset).headline
    return result.get(alignment, {}).get(headline)


def scored_of_official(result: Mapping[str, Any]) -> str:
    """How much of the official split one dataset's result scored, e.g. "3 of 654 official
    samples scored"."""
    scored, official = result["num_scored"], result.get("num_official")
    if official is None:
        return f"{scored} samples scored (the official split's size is unknown)"
    return f"{scored} of {official} official samples scored"


def headline_line(result: Mapping[str, Any]) -> str:
    """One dataset's result on one line: the headline metric under both alignments, the samples
    it averages, the skipped ones, and whether the split was scored partially."""
    headline = result["headline"]
    values = {a.value: result[a.value].get(headline) for a in Alignment}
    shown = ", ".join(f"{a} {headline} {v:.4f}" for a, v in values.items() if v is not None)
    line = f"{shown} over {result['num_scored']} of {result['num_samples']} samples"
    too_few = result["num_samples"] - result["num_scored"]
    if too_few:
        line += f" ({too_few} with too few valid pixels)"
    if result.get("bad_samples"):
        line += f"; {len(result['bad_samples'])} unreadable samples skipped"
    if "partial" in result:
        line += f"; partial split: {scored_of_official(result)}"
    return line


def average_ranks(table: list[list[float | None]]) -> list[float | None]:
    """Mean rank per row over the columns (1 = lowest value; ties share the mean rank).
    A row missing a value is not ranked in that column; a row with no values gets ``None``."""
    ranks: list[list[float]] = [[] for _ in table]
    for column in range(len(table[0]) if table else 0):
        present = [(row[column], i) for i, row in enumerate(table) if row[column] is not None]
        for value, i in present:
            below = sum(1 for v, _ in present if v < value)
            ties = sum(1 for v, _ in present if v == value)
            ranks[i].append(below + (ties + 1) / 2)
    return [sum(r) / len(r) if r else None for r in ranks]


def _dataset_order(names: set[str]) -> list[str]:
    return [d for d in PAPER_DATASETS if d in names] + sorted(names - set(PAPER_DATASETS))


def results_table(results: Mapping[str, Mapping[str, Any]], alignment: str = "default") -> str:
    """One row per method (``results``: method -> ``{dataset: result}``, as
    :func:`read_summary` gives), the paper's columns (TUM δ, NYU δ, Sintel rel, DIW WHDR, ETH3D
    rel, iBims rel, then others) and the average rank, rows sorted by it (best first), as a
    markdown table (:func:`gp2.tables.markdown_table`). A value from a partially scored split
    is marked :data:`PARTIAL_MARK` and explained below the table."""
    datasets = _dataset_order({d for summary in results.values() for d in summary})
    values = [
        [headline_value(s[d], d, alignment) if d in s else None for d in datasets]
        for s in results.values()
    ]
    ranks = average_ranks(values)
    header = ["method"] + [_column_title(d, results) for d in datasets] + ["rank"]
    rows, notes = [], []
    # Best average rank first; rows without one last; ties keep the order given.
    ranked = sorted(
        zip(results.items(), values, ranks), key=lambda r: math.inf if r[2] is None else r[2]
    )
    for (name, summary), row, rank in ranked:
        cells = [_fmt(v) for v in row] + ([f"{rank:.2f}"] if rank is not None else ["–"])
        for k, dataset in enumerate(datasets):
            if "partial" in summary.get(dataset, {}):
                cells[k] += PARTIAL_MARK
                who = f"{name} " if len(results) > 1 else ""
                notes.append(f"{PARTIAL_MARK} {who}{dataset}: partial split, "
                             f"{scored_of_official(summary[dataset])}")  # fmt: skip
        rows.append([name, *cells])
    table = tables.markdown_table(header, rows)
    return table + ("\n" + "\n".join(notes) + "\n" if notes else "")


def _column_title(dataset: str, results: Mapping[str, Mapping[str, Any]]) -> str:
    headline = next((s[dataset].get("headline") for s in results.values() if dataset in s), None)
    if headline is None:
        headline = PROTOCOLS.get(dataset if dataset in PROTOCOLS else "synthetic").headline
    symbol = METRIC_TITLES.get(headline, headline)
    return f"{dataset} {symbol}"


def _fmt(value: float | None) -> str:
    return "–" if value is None or math.isnan(value) else f"{value:.3f}"


def colorize_depth(
    depth: np.ndarray,
    mask: np.ndarray | None = None,
    vmin: float | None = None,
    vmax: float | None = None,
) -> np.ndarray:
    """Depth ``[H,W]`` -> BGR uint8 ``[H,W,3]`` (near = bright, far = dark, as inverse depth;
    invalid pixels black). ``vmin/vmax`` default to the 2nd/98th percentile of valid depths."""
    depth = np.asarray(depth, dtype=np.float64)
    valid = (
        np.isfinite(depth) & (depth > 0) if mask is None else np.asarray(mask, bool) & (depth > 0)
    )
    if not valid.any():
        return np.zeros((*depth.shape, 3), np.uint8)
    lo = vmin if vmin is not None else float(np.percentile(depth[valid], 2))
    hi = vmax if vmax is not None else float(np.percentile(depth[valid], 98))
    image = _depth_colors(_nearness(np.where(valid, depth, hi), lo, hi))
    image[~valid] = 0
    return image


def _nearness(depth: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Where ``depth`` sits between ``hi`` (0) and ``lo`` (1), linear in inverse depth: the one
    colour scale of :func:`colorize_depth` and :func:`depth_colorbar`."""
    hi = max(hi, lo * (1 + 1e-6))
    inverse = 1.0 / np.clip(depth, lo, hi)
    return np.clip((inverse - 1.0 / hi) / (1.0 / lo - 1.0 / hi), 0.0, 1.0)


def _depth_colors(nearness: np.ndarray) -> np.ndarray:
    return cv2.applyColorMap((255 * nearness).astype(np.uint8), cv2.COLORMAP_INFERNO)


# Colour bar layout (pixels): the bar's width, the margin above and below it (room for the end
# ticks' text) and the width of the tick-label column; the label runs up its right side.
COLORBAR_WIDTH, COLORBAR_PAD, COLORBAR_TEXT = 16, 10, 58
COLORBAR_TICKS = 5
_FONT, _FONT_SCALE = cv2.FONT_HERSHEY_SIMPLEX, 0.4


def depth_colorbar(height: int, vmin: float, vmax: float, label: str) -> np.ndarray:
    """The colour scale of ``colorize_depth(..., vmin=vmin, vmax=vmax)`` as a BGR uint8 panel
    ``[height, W, 3]``: a vertical bar, near (``vmin``) at the top and far (``vmax``) at the
    bottom, ticked at :data:`COLORBAR_TICKS` depths (in the map's units) and labelled ``label``
    (e.g. ``"depth (up to scale)"``) along its side. Needs ``height >= 64``."""
    if height < 64:
        raise ValueError(f"a colour bar needs a height of at least 64 pixels, got {height}")
    hi = max(vmax, vmin * (1 + 1e-6))
    rows = height - 2 * COLORBAR_PAD
    near = np.linspace(1.0, 0.0, rows)[:, None].repeat(COLORBAR_WIDTH, axis=1)
    _, text_height = cv2.getTextSize(label, _FONT, _FONT_SCALE, 1)[0]
    panel = np.full(
        (height, 4 + COLORBAR_WIDTH + COLORBAR_TEXT + text_height + 8, 3), 255, np.uint8
    )
    panel[COLORBAR_PAD : COLORBAR_PAD + rows, 4 : 4 + COLORBAR_WIDTH] = _depth_colors(near)
    for nearness in np.linspace(1.0, 0.0, COLORBAR_TICKS):
        row = COLORBAR_PAD + int(round((1.0 - nearness) * (rows - 1)))
        depth = 1.0 / (1.0 / hi + nearness * (1.0 / vmin - 1.0 / hi))
        x = 4 + COLORBAR_WIDTH
        panel[row, x : x + 4] = 0
        cv2.putText(panel, f"{depth:.3g}", (x + 6, row + 4), _FONT, _FONT_SCALE, (0, 0, 0), 1,
                    cv2.LINE_AA)  # fmt: skip
    # The label, written left to right and turned to run upwards beside the ticks.
    text = np.full((text_height + 8, height, 3), 255, np.uint8)
    cv2.putText(text, label, (COLORBAR_PAD, text_height + 2), _FONT, _FONT_SCALE, (0, 0, 0), 1,
                cv2.LINE_AA)  # fmt: skip
    panel[:, -text.shape[0] :] = np.rot90(text)
    return panel


def prediction_picture(
    image_rgb: np.ndarray,
    depth: np.ndarray,
    vmin: float,
    vmax: float,
    label: str,
    height_range: tuple[int, int] = (256, 1024),
) -> np.ndarray:
    """BGR uint8: the image | its depth coloured by :func:`colorize_depth` on ``[vmin, vmax]`` |
    that colour scale (:func:`depth_colorbar`, labelled ``label``), all at one height: the
    image's, brought within ``height_range`` (pixels) so that a thumbnail stays legible and a
    24-Mpx photo stays a picture. ``image_rgb`` is float ``[H,W,3]`` in [0, 1]."""
    height, width = depth.shape
    target = int(np.clip(height, *height_range))
    size = (max(1, round(width * target / height)), target)
    shrink = target < height
    interp = cv2.INTER_AREA if shrink else cv2.INTER_NEAREST
    rgb = cv2.resize(np.asarray(image_rgb, np.float32), size, interpolation=interp)
    rgb = (255 * np.clip(rgb, 0, 1) + 0.5).astype(np.uint8)[:, :, ::-1]
    shown = cv2.resize(np.asarray(depth, np.float32), size, interpolation=interp)
    panels = [
        rgb,
        colorize_depth(shown, vmin=vmin, vmax=vmax),
        depth_colorbar(target, vmin, vmax, label),
    ]
    return side_by_side([np.ascontiguousarray(p) for p in panels])


def colorize_error(error: np.ndarray, mask: np.ndarray, vmax: float = 0.5) -> np.ndarray:
    """A non-negative error map (e.g. ``|d - d*| / d*``) -> BGR uint8, 0 dark to ``vmax`` bright."""
    scaled = np.clip(np.nan_to_num(np.asarray(error, np.float64)) / vmax, 0, 1)
    image = cv2.applyColorMap((255 * scaled).astype(np.uint8), cv2.COLORMAP_MAGMA)
    image[~np.asarray(mask, bool)] = 0
    return image


def side_by_side(panels: list[np.ndarray], gap: int = 4) -> np.ndarray:
    """BGR uint8 panels of one height joined left to right with a white gap."""
    height = panels[0].shape[0]
    spacer = np.full((height, gap, 3), 255, np.uint8)
    parts: list[np.ndarray] = []
    for panel in panels:
        if panel.shape[0] != height:
            raise ValueError(f"panels must share a height, got {panel.shape[0]} and {height}")
        parts += [panel, spacer]
    return np.concatenate(parts[:-1], axis=1)


def write_png(path: str | Path, image_bgr: np.ndarray) -> Path:
    """A BGR uint8 image as PNG (atomic)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, data = cv2.imencode(".png", image_bgr)
    if not ok:
        raise ValueError(f"cannot encode {path} as PNG")
    write_bytes_atomic(path, data.tobytes())
    return path


def depth_triptych_rows(
    images: Sequence[np.ndarray],
    target_depths: Sequence[np.ndarray],
    masks: Sequence[np.ndarray],
    pred_depths: Sequence[np.ndarray],
) -> np.ndarray:
    """RGB uint8 ``[N*H, 3*W, 3]``: per sample a row of image | target | prediction, depths
    coloured by :func:`colorize_depth` (each on its own percentiles, so a target known only up
    to scale, or up to scale and shift, still shows its structure). ``images`` are RGB ``[H,W,3]``
    in [0, 1]; ``target_depths`` are 0 where ``masks`` is False; predictions are valid throughout.
    """
    rows = []
    for image, target, mask, pred in zip(images, target_depths, masks, pred_depths, strict=True):
        rgb = (np.clip(image, 0, 1) * 255).astype(np.uint8)
        target_bgr = colorize_depth(target, np.asarray(mask, bool))
        pred_bgr = colorize_depth(pred)
        rows.append(np.concatenate([rgb, target_bgr[..., ::-1], pred_bgr[..., ::-1]], axis=1))
    return np.concatenate(rows, axis=0)
