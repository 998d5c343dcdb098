"""Procedural solid textures: a value in [0, 1] per world point, mixed between two colours.

Solid (3D) textures need no surface parameterisation, so one mechanism serves planes, spheres and
cylinders, and a left and a right view see the same surface pattern (what stereo matching needs).
Per-point work is arithmetic, ``floor`` and table look-ups only, so results are bit-identical on
any machine.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

NOISE_PERIOD = 16  # lattice cells before the value-noise table repeats


@dataclass
class Material:
    """One surface look: texture ``kind``, ``frequency`` (cycles per metre), a rotation and an
    offset of the texture lattice, two RGB colours in [0, 1]."""

    kind: str
    frequency: float
    rotation: np.ndarray  # [3, 3]
    offset: np.ndarray  # [3]
    colour_a: np.ndarray  # [3]
    colour_b: np.ndarray  # [3]


def _smooth(x: np.ndarray) -> np.ndarray:
    return x * x * (3.0 - 2.0 * x)


def _frac(x: np.ndarray) -> np.ndarray:
    return x - np.floor(x)


def value_noise(q: np.ndarray, table: np.ndarray) -> np.ndarray:
    """Smooth value noise in [0, 1] at lattice coordinates ``q`` ``[3, M]``; ``table`` holds
    ``NOISE_PERIOD**3`` random values."""
    cell = np.floor(q)
    f = _smooth(q - cell)
    i = cell.astype(np.int64) & (NOISE_PERIOD - 1)
    j = (i + 1) & (NOISE_PERIOD - 1)
    total = 0.0
    for cx, wx in ((i[0], 1.0 - f[0]), (j[0], f[0])):
        for cy, wy in ((i[1], 1.0 - f[1]), (j[1], f[1])):
            base = (cx * NOISE_PERIOD + cy) * NOISE_PERIOD
            w = wx * wy
            total = total + w * ((1.0 - f[2]) * table[base + i[2]] + f[2] * table[base + j[2]])
    return total


def _checker(q, table):
    return (np.floor(q[0]) + np.floor(q[1]) + np.floor(q[2])) % 2.0


def _stripes(q, table):
    tri = np.abs(2.0 * _frac(q[0]) - 1.0)
    return _smooth(np.clip((tri - 0.3) / 0.4, 0.0, 1.0))


def _noise(q, table):
    return (2.0 * value_noise(q, table) + value_noise(2.03 * q + 5.1, table)) / 3.0


def _marble(q, table):
    return np.abs(2.0 * _frac(q[0] + 1.5 * value_noise(q, table)) - 1.0)


def _bricks(q, table):
    row = np.floor(2.0 * q[2])
    x = _frac(q[0] + 0.5 * (row % 2.0))
    z = _frac(2.0 * q[2])
    mortar = (x < 0.06) | (z < 0.12)
    return np.where(mortar, np.float32(1.0), 0.25 * value_noise(4.0 * q, table))


def _dots(q, table):
    r = _frac(q) - 0.5
    return (dot3(r, r) < 0.09).astype(q.dtype)


def _grid(q, table):
    f = _frac(q)
    edge = (f[0] < 0.08) | (f[1] < 0.08) | (f[2] < 0.08)
    return edge.astype(q.dtype)


def _plain(q, table):
    return np.zeros(q.shape[1:], q.dtype)


def dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


TEXTURES: dict[str, Callable[[np.ndarray, np.ndarray], np.ndarray]] = {
    "checker": _checker,
    "stripes": _stripes,
    "noise": _noise,
    "marble": _marble,
    "bricks": _bricks,
    "dots": _dots,
    "grid": _grid,
    "plain": _plain,
}
TEXTURE_NAMES = tuple(TEXTURES)


def texture_albedo(
    material: Material, points: np.ndarray, table: np.ndarray, footprint_m: np.ndarray | None = None
) -> np.ndarray:
    """RGB albedo ``[3, M]`` of ``material`` at world points ``[3, M]`` (metres).

    ``footprint_m`` (metres per pixel at each point) fades patterns finer than ~2 pixels per
    cycle to their mean colour: a cheap stand-in for anti-aliasing, so that distant textures
    read as texture, not as sampling noise.
    """
    r, s, off = material.rotation.tolist(), points * material.frequency, material.offset.tolist()
    q = np.stack([r[k][0] * s[0] + r[k][1] * s[1] + r[k][2] * s[2] + off[k] for k in range(3)])
    value = TEXTURES[material.kind](q, table)
    if footprint_m is not None and material.kind != "plain":
        cycles_per_pixel = footprint_m * material.frequency
        fade = np.clip(2.0 - 5.0 * cycles_per_pixel, 0.0, 1.0)  # 1 below 0.2, 0 above 0.4
        value = 0.5 + (value - 0.5) * fade
    a = material.colour_a.astype(points.dtype)[:, None]
    b = material.colour_b.astype(points.dtype)[:, None]
    return a + (b - a) * value


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random 3x3 rotation (from a unit quaternion)."""
    w, x, y, z = rng.normal(size=4)
    n = np.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
