"""Analytic ray-shape intersections, vectorised over rays.

Rays are ``o + t d`` with origins ``o`` and directions ``d`` as arrays whose first axis holds the
x, y, z components (world frame, metres, z up); any trailing shape broadcasts. Directions are not
normalised: the renderer gives primary rays a camera-frame z of 1, so that ``t`` is z-depth.
Every ``hit`` returns ``(t, face)``: ``t`` is ``inf`` where the ray misses (or the hit is behind
``EPS``), ``face`` indexes the shape's ``plane_ids``/``materials`` (``-1`` plane id = curved).
Only arithmetic, ``sqrt`` and comparisons touch per-ray values, all correctly rounded in IEEE
754, so the same scene renders to the same bits on any machine.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

EPS = 1e-6


def dot(a, b) -> np.ndarray:
    """Component-wise dot product of two ``[3, ...]`` vectors (broadcasting)."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors (``np.cross`` costs ~30x more on tiny inputs)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def _safe_div(num, den) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return num / den


def _floats(v) -> tuple[float, float, float]:
    # Python floats keep float32 ray arrays float32 (NumPy scalars would upcast them).
    return float(v[0]), float(v[1]), float(v[2])


def _corners(centre: np.ndarray, half: np.ndarray) -> np.ndarray:
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    return centre + signs * half


def _first_hit(t: np.ndarray) -> np.ndarray:
    return np.where(t > EPS, t, np.inf)


def axis_face_normal(face: np.ndarray, cos: float = 1.0, sin: float = 0.0) -> np.ndarray:
    """Normals ``[3, M]`` of box faces: face ``2k`` is +axis ``k``, ``2k+1`` is -axis ``k``,
    axes turned by the yaw whose cosine and sine are given."""
    table = np.array(
        [[cos, sin, 0], [-cos, -sin, 0], [-sin, cos, 0], [sin, -cos, 0], [0, 0, 1], [0, 0, -1]],
        np.float32,
    )
    return np.take(table, face, axis=0).T


@dataclass
class Shape:
    """Base: per-face material and plane ids; ``occluder`` shapes cast shadows."""

    materials: tuple[int, ...]
    plane_ids: tuple[int, ...]
    occluder: bool = True

    def hit(self, o, d) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def normal(self, p: np.ndarray, face: np.ndarray) -> np.ndarray:
        """Unit world normals ``[3, M]`` at surface points ``p`` ``[3, M]`` of faces ``face``."""
        raise NotImplementedError

    def bound(self) -> tuple[np.ndarray, float] | None:
        """Bounding sphere ``(centre, radius)``, or ``None`` for shapes seen by every ray."""
        return None

    def hull(self) -> np.ndarray | None:
        """World points ``[N, 3]`` whose convex hull holds the shape (for screen culling)."""
        bound = self.bound()
        if bound is None:
            return None
        centre, radius = bound
        return _corners(centre, np.full(3, radius))


@dataclass
class Sphere(Shape):
    centre: np.ndarray = None  # type: ignore[assignment]
    radius: float = 1.0

    def hit(self, o, d):
        c = _floats(self.centre)
        oc = (o[0] - c[0], o[1] - c[1], o[2] - c[2])
        a, b = dot(d, d), dot(oc, d)
        disc = b * b - a * (dot(oc, oc) - self.radius**2)
        t = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
        t = np.where(disc >= 0.0, _first_hit(t), np.inf)
        return t, np.zeros(np.shape(t), np.int64)

    def normal(self, p, face):
        n = p - self.centre.astype(p.dtype)[:, None]
        return n / np.sqrt(dot(n, n))

    def bound(self):
        return self.centre, self.radius


@dataclass
class Box(Shape):
    """A box of half sizes ``half`` turned by ``yaw`` (radians) about the vertical axis.

    Faces ``2k`` / ``2k+1`` are the +/- sides of local axis ``k``.
    """

    centre: np.ndarray = None  # type: ignore[assignment]
    half: np.ndarray = None  # type: ignore[assignment]
    yaw: float = 0.0

    def __post_init__(self) -> None:
        self._cos, self._sin = float(np.cos(self.yaw)), float(np.sin(self.yaw))

    def _local(self, v, origin: bool):
        x, y, z = v[0], v[1], v[2]
        if origin:
            c = _floats(self.centre)
            x, y, z = x - c[0], y - c[1], z - c[2]
        return (self._cos * x + self._sin * y, self._cos * y - self._sin * x, z)

    def hit(self, o, d):
        lo, ld = self._local(o, True), self._local(d, False)
        half = _floats(self.half)
        t_near = t_far = axis = None
        for k in range(3):
            inv = _safe_div(1.0, ld[k])
            t1, t2 = (-half[k] - lo[k]) * inv, (half[k] - lo[k]) * inv
            near, far = np.minimum(t1, t2), np.maximum(t1, t2)
            if k == 0:
                t_near, t_far, axis = near, far, np.zeros(np.shape(near), np.int64)
            else:
                axis = np.where(near > t_near, k, axis)
                t_near, t_far = np.maximum(t_near, near), np.minimum(t_far, far)
        t = np.where(t_near <= t_far, _first_hit(t_near), np.inf)
        along = np.where(axis == 0, ld[0], np.where(axis == 1, ld[1], ld[2]))
        return t, 2 * axis + (along > 0)

    def normal(self, p, face):
        return axis_face_normal(face, self._cos, self._sin)

    def bound(self):
        return self.centre, float(np.sqrt(dot(self.half, self.half)))

    def hull(self):
        local = _corners(np.zeros(3), self.half)
        x = self._cos * local[:, 0] - self._sin * local[:, 1]
        y = self._sin * local[:, 0] + self._cos * local[:, 1]
        return self.centre + np.stack([x, y, local[:, 2]], axis=1)


@dataclass
class Room(Shape):
    """The inside of an axis-aligned box: every ray from inside hits it. Faces as in ``Box``,
    with normals pointing inwards (face ``2k`` is the low wall of axis ``k``)."""

    low: np.ndarray = None  # type: ignore[assignment]
    high: np.ndarray = None  # type: ignore[assignment]
    occluder: bool = False

    def hit(self, o, d):
        t = face = None
        for k in range(3):
            wall = np.where(d[k] > 0, self.high[k], self.low[k]).astype(d.dtype, copy=False)
            tk = _safe_div(wall - o[k], d[k])
            tk = np.where(np.isnan(tk), np.inf, tk)
            fk = 2 * k + (d[k] > 0)
            if k == 0:
                t, face = tk, np.broadcast_to(fk, np.shape(tk)).astype(np.int64)
            else:
                face = np.where(tk < t, fk, face)
                t = np.minimum(t, tk)
        return _first_hit(t), face

    def normal(self, p, face):
        return axis_face_normal(face)


@dataclass
class Cylinder(Shape):
    """A vertical cylinder standing on ``base`` (x, y, z of the bottom centre).

    Faces: 0 side (curved), 1 top cap, 2 bottom cap.
    """

    base: np.ndarray = None  # type: ignore[assignment]
    radius: float = 0.5
    height: float = 1.0

    def hit(self, o, d):
        base = _floats(self.base)
        ox, oy, oz = o[0] - base[0], o[1] - base[1], o[2] - base[2]
        a = d[0] * d[0] + d[1] * d[1]
        b = ox * d[0] + oy * d[1]
        disc = b * b - a * (ox * ox + oy * oy - self.radius**2)
        t = _safe_div(-b - np.sqrt(np.maximum(disc, 0.0)), a)
        z = oz + t * d[2]
        t = np.where((disc >= 0) & (z >= 0) & (z <= self.height), _first_hit(t), np.inf)
        face = np.zeros(np.shape(t), np.int64)
        for cap_z, cap_face in ((self.height, 1), (0.0, 2)):
            tc = _safe_div(cap_z - oz, d[2])
            px, py = ox + tc * d[0], oy + tc * d[1]
            inside = (px * px + py * py <= self.radius**2) & (tc > EPS) & (tc < t)
            t, face = np.where(inside, tc, t), np.where(inside, cap_face, face)
        return t, face

    def normal(self, p, face):
        side = face == 0
        dx, dy = p[0] - float(self.base[0]), p[1] - float(self.base[1])
        length = np.sqrt(dx * dx + dy * dy)
        nx = np.where(side, dx / length, 0.0)
        ny = np.where(side, dy / length, 0.0)
        nz = np.where(side, 0.0, np.where(face == 1, 1.0, -1.0))
        return np.stack((nx, ny, nz))

    def bound(self):
        centre = self.base + np.array([0.0, 0.0, self.height / 2])
        return centre, float(np.hypot(self.radius, self.height / 2))

    def hull(self):
        half = np.array([self.radius, self.radius, self.height / 2])
        return _corners(self.base + np.array([0.0, 0.0, self.height / 2]), half)


@dataclass
class Panel(Shape):
    """A thin rectangle (any orientation): centre, unit normal, unit in-plane axes, half sizes."""

    centre: np.ndarray = None  # type: ignore[assignment]
    axis_u: np.ndarray = None  # type: ignore[assignment]
    axis_v: np.ndarray = None  # type: ignore[assignment]
    half_u: float = 0.5
    half_v: float = 0.5

    def __post_init__(self) -> None:
        n = cross(self.axis_u, self.axis_v)
        self._normal = n / np.sqrt(dot(n, n))

    def hit(self, o, d):
        n, c = _floats(self._normal), _floats(self.centre)
        t = _safe_div(dot(c, n) - dot(o, n), dot(d, n))
        rel = (o[0] + t * d[0] - c[0], o[1] + t * d[1] - c[1], o[2] + t * d[2] - c[2])
        inside = (np.abs(dot(rel, _floats(self.axis_u))) <= self.half_u) & (
            np.abs(dot(rel, _floats(self.axis_v))) <= self.half_v
        )
        t = np.where(inside, _first_hit(t), np.inf)
        return t, np.zeros(np.shape(t), np.int64)

    def normal(self, p, face):
        return np.broadcast_to(self._normal[:, None], p.shape).copy()

    def bound(self):
        return self.centre, float(np.hypot(self.half_u, self.half_v))

    def hull(self):
        u, v = self.half_u * self.axis_u, self.half_v * self.axis_v
        return self.centre + np.stack([u + v, u - v, -u + v, -u - v])


@dataclass
class Ground(Shape):
    """The plane z = 0 inside a disc (keeps every ground depth finite and below the far cap)."""

    centre_xy: tuple[float, float] = (0.0, 0.0)
    radius: float = 60.0
    occluder: bool = False

    def hit(self, o, d):
        t = _safe_div(-o[2], d[2])
        px, py = o[0] + t * d[0] - self.centre_xy[0], o[1] + t * d[1] - self.centre_xy[1]
        t = np.where(px * px + py * py <= self.radius**2, _first_hit(t), np.inf)
        t = np.where(np.isnan(t), np.inf, t)
        return t, np.zeros(np.shape(t), np.int64)

    def normal(self, p, face):
        n = np.zeros_like(p)
        n[2] = 1.0
        return n
