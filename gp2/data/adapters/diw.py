"""Depth in the Wild (Chen et al., NeurIPS 2016), test set (evaluation): one ordinal pair per image.

As the official GP² evaluation reads it (docs/design.md §10), under ROOT::

    ROOT/DIW_test.csv        lines alternate: an image path (``./DIW_test/<...>``, relative to
                             ROOT after its leading ``./``), then ``yA,xA,yB,xB,rel,w,h``
    ROOT/DIW_test/<...>      the images (JPEG content whatever the suffix)

Coordinates are 1-based (row, column) of the image as stored; ``rel`` is ``>`` when point A is
farther than B, ``<`` when nearer. As the official code: minus one, clipped into the image,
floored. The sample serves the pair as ``ordinal`` (``[1,5]`` int64 ``yA,xA,yB,xB,rel``, rel
+1 for ``>``, see ``gp2.evaluation.metrics.PAIR_FIELDS``); ``target``/``mask`` hold only the
pair's two points (depth 2 at the farther, 1 at the nearer: only their order is ground truth),
so no dense metric can be computed from them. The protocol ``diw`` scores WHDR.

The official evaluation scores every entry of ``DIW_test.csv`` (its loader has no other list,
and its README points to the DIW authors' test set as distributed), so the csv is the official
sample list: the completeness report expects each of its entries, in its order, and the
manifest lists them so.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import ClassVar

import numpy as np

from gp2.data.adapters._evalbase import EvalDepthDataset, Survey, guarded
from gp2.data.base import RawSample
from gp2.data.io import read_image_rgb
from gp2.errors import SampleReadError
from gp2.registry import DATASETS

CSV_NAME = "DIW_test.csv"
PAIR_COLUMNS = ("yA", "xA", "yB", "xB", "rel", "w", "h")
RELATIONS = {">": 1, "<": -1}  # A farther than B / A nearer than B


def read_diw_csv(path: Path) -> list[tuple[str, list[str]]]:
    """``[(image path as written, [yA, xA, yB, xB, rel, w, h])]`` of a DIW csv."""

    def parse() -> list[tuple[str, list[str]]]:
        lines = [line.strip() for line in path.read_text().splitlines() if line.strip()]
        if len(lines) % 2:
            raise ValueError(f"{len(lines)} lines: expected pairs of (image path, pair) lines")
        entries = []
        for image, pair in zip(lines[0::2], lines[1::2]):
            fields = pair.split(",")
            if len(fields) != len(PAIR_COLUMNS) or fields[4] not in RELATIONS:
                raise ValueError(f"malformed pair line {pair!r} (want {','.join(PAIR_COLUMNS)})")
            entries.append((image, fields))
        return entries

    return guarded(path, "DIW annotations", parse)


def image_relpath(written: str) -> str:
    """The csv's image path relative to ROOT (the official code drops its leading ``./``)."""
    return written[2:] if written.startswith("./") else written


def pixel_pair(fields: list[str], height: int, width: int) -> np.ndarray:
    """``[1,5]`` int64 ``yA,xA,yB,xB,rel``: 1-based coordinates minus one, clipped into the
    image, floored (the official rule)."""
    ya, xa, yb, xb = (float(v) - 1.0 for v in fields[:4])
    rows = [math.floor(min(max(v, 0.0), height - 1)) for v in (ya, yb)]
    cols = [math.floor(min(max(v, 0.0), width - 1)) for v in (xa, xb)]
    return np.array([[rows[0], cols[0], rows[1], cols[1], RELATIONS[fields[4]]]], dtype=np.int64)


@DATASETS.register("diw")
class DIW(EvalDepthDataset):
    """DIW test images with their ordinal pair (see the module docstring)."""

    name = "diw"
    protocol = "diw"
    columns = ("image", "pair")
    path_columns = ("image",)  # ``pair``: the csv's pair line, yA,xA,yB,xB,rel,w,h
    # No fixed count: the csv is the official list (survey's ``expected``: its entries).
    expected_counts: ClassVar[dict[str, int]] = {}

    @classmethod
    def survey(cls, root: Path, split: str) -> Survey:
        cls.check_split(split)
        csv = root / CSV_NAME
        if not csv.is_file():
            return Survey(missing=[f"{csv} (the DIW test annotations)"])
        entries = read_diw_csv(csv)
        survey = Survey(expected=len(entries))
        for written, fields in entries:
            image = root / image_relpath(written)
            if image.is_file():
                survey.rows.append({"image": image_relpath(written), "pair": ",".join(fields)})
            else:
                survey.missing.append(str(image))
        return survey

    @classmethod
    def row_id(cls, row: dict[str, str]) -> str:
        """The image path under ``DIW_test/`` without its suffix, ``/`` -> ``__``."""
        path = Path(row["image"])
        parts = path.with_suffix("").parts
        return "__".join(parts[1:] if parts[0] == "DIW_test" and len(parts) > 1 else parts)

    def read(self, row: dict[str, str]) -> RawSample:
        image_path = self.path(row, "image")
        image = read_image_rgb(image_path)
        height, width = image.shape[:2]
        fields = row["pair"].split(",")
        if len(fields) != len(PAIR_COLUMNS) or fields[4] not in RELATIONS:
            raise SampleReadError(image_path, f"malformed DIW pair {row['pair']!r}")
        pair = pixel_pair(fields, height, width)
        ya, xa, yb, xb, rel = pair[0].tolist()
        target = np.zeros((height, width), dtype=np.float32)
        target[ya, xa], target[yb, xb] = (2.0, 1.0) if rel > 0 else (1.0, 2.0)
        return {"image": image, "target": target, "mask": target > 0, "ordinal": pair}
