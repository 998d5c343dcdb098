"""Line plots drawn with OpenCV (the project has no plotting dependency).

Enough for result figures: a log or linear x axis, one polyline with markers per series, a dashed
horizontal reference line, ticks, labels and a legend.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np

from gp2.evaluation.report import write_png

COLORS_BGR = ((180, 119, 31), (14, 127, 255), (44, 160, 44), (40, 39, 214), (189, 103, 148))
FONT = cv2.FONT_HERSHEY_SIMPLEX


def _nice_ticks(low: float, high: float, count: int = 5) -> list[float]:
    span = max(high - low, 1e-12)
    step = 10 ** math.floor(math.log10(span / count))
    step *= min((m for m in (1, 2, 5, 10) if span / (step * m) <= count), default=10)
    first = math.ceil(low / step) * step
    return [first + i * step for i in range(int((high - first) / step + 1e-9) + 1)]


def line_plot(
    path: str | Path,
    series: Mapping[str, tuple[Sequence[float], Sequence[float]]],
    *,
    title: str,
    xlabel: str,
    ylabel: str,
    log_x: bool = False,
    hlines: Mapping[str, float] | None = None,
    size: tuple[int, int] = (520, 760),
) -> Path:
    """Write a PNG with one line per ``series`` entry ``name: (xs, ys)`` (None/NaN ys skipped)
    and a dashed line per ``hlines`` entry ``name: y``."""
    height, width = size
    left, right, top, bottom = 80, 210, 50, 60
    image = np.full((height, width, 3), 255, np.uint8)
    fx = (lambda x: math.log10(x)) if log_x else (lambda x: x)
    xs_all = [fx(x) for xs, _ in series.values() for x in xs]
    ys_all = [y for _, ys in series.values() for y in ys if y is not None and math.isfinite(y)]
    ys_all += list((hlines or {}).values())
    x_lo, x_hi = min(xs_all), max(xs_all)
    y_lo, y_hi = 0.0, max(ys_all) * 1.08 if ys_all else 1.0
    pad = 0.05 * max(x_hi - x_lo, 1e-9)
    x_lo, x_hi = x_lo - pad, x_hi + pad

    def to_px(x: float, y: float) -> tuple[int, int]:
        u = left + (fx(x) - x_lo) / (x_hi - x_lo) * (width - left - right)
        v = height - bottom - (y - y_lo) / (y_hi - y_lo) * (height - top - bottom)
        return int(round(u)), int(round(v))

    _axes(image, left, right, top, bottom, title, xlabel, ylabel)
    for y in _nice_ticks(y_lo, y_hi):
        u, v = to_px(10**x_lo if log_x else x_lo, y)
        cv2.line(image, (left, v), (width - right, v), (230, 230, 230), 1)
        cv2.putText(image, f"{y:.3g}", (8, v + 4), FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    for x in sorted({x for xs, _ in series.values() for x in xs}):
        u, _ = to_px(x, 0.0)
        cv2.putText(image, f"{x:g}", (u - 12, height - bottom + 18), FONT, 0.4, (0, 0, 0), 1)
    legend = []
    for i, (name, (xs, ys)) in enumerate(series.items()):
        color = COLORS_BGR[i % len(COLORS_BGR)]
        points = [to_px(x, y) for x, y in zip(xs, ys) if y is not None and math.isfinite(y)]
        for a, b in zip(points, points[1:]):
            cv2.line(image, a, b, color, 2, cv2.LINE_AA)
        for p in points:
            cv2.circle(image, p, 4, color, -1, cv2.LINE_AA)
        legend.append((name, color, False))
    for j, (name, y) in enumerate((hlines or {}).items()):
        color = COLORS_BGR[(len(series) + j) % len(COLORS_BGR)]
        v = to_px(10**x_lo if log_x else x_lo, y)[1]
        for u in range(left, width - right, 12):
            cv2.line(image, (u, v), (min(u + 6, width - right), v), color, 2)
        legend.append((name, color, True))
    for k, (name, color, dashed) in enumerate(legend):
        v = top + 20 + 22 * k
        u0 = width - right + 12
        cv2.line(image, (u0, v), (u0 + 24, v), color, 2 if not dashed else 1, cv2.LINE_AA)
        cv2.putText(image, name, (u0 + 30, v + 4), FONT, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    return write_png(path, image)


def _axes(image, left, right, top, bottom, title, xlabel, ylabel) -> None:
    height, width = image.shape[:2]
    black = (0, 0, 0)
    cv2.rectangle(image, (left, top), (width - right, height - bottom), black, 1)
    cv2.putText(image, title, (left, top - 18), FONT, 0.55, black, 1, cv2.LINE_AA)
    cv2.putText(image, xlabel, (left + 10, height - 15), FONT, 0.45, black, 1, cv2.LINE_AA)
    cv2.putText(image, ylabel, (8, top - 4), FONT, 0.45, black, 1, cv2.LINE_AA)
