"""Point clouds: from depth maps, to PLY files (MeshLab / Open3D), and to pictures.

Points are camera-frame ``x`` right, ``y`` down, ``z`` forward (``gp2.geometry.unproject``), in
the unit of the depth they come from. Colours are RGB uint8. The renderer splats points into a
z-buffer with numpy only, so side-by-side pictures need no GL.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from gp2.fileio import write_bytes_atomic
from gp2.geometry import unproject

_PLY_PROPERTIES = (
    ("x", "f4"),
    ("y", "f4"),
    ("z", "f4"),
    ("red", "u1"),
    ("green", "u1"),
    ("blue", "u1"),
)


def depth_to_points(
    depth: np.ndarray, intrinsics: np.ndarray, mask: np.ndarray, image_rgb: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Valid pixels of a z-depth ``[H,W]`` -> points ``[N,3]`` float32 and colours ``[N,3]`` uint8
    (from ``image_rgb`` float ``[H,W,3]`` in [0,1], grey when absent)."""
    depth_t = torch.as_tensor(np.asarray(depth, np.float32))
    k = torch.as_tensor(np.asarray(intrinsics, np.float32))
    points = unproject(torch.where(depth_t > 0, depth_t, 0.0), k).numpy()
    keep = np.asarray(mask, bool) & np.isfinite(depth) & (depth > 0)
    if image_rgb is None:
        colors = np.full((int(keep.sum()), 3), 180, np.uint8)
    else:
        colors = (255 * np.clip(np.asarray(image_rgb)[keep], 0, 1) + 0.5).astype(np.uint8)
    return points[keep].astype(np.float32), colors


def write_ply(
    path: str | Path, points: np.ndarray, colors: np.ndarray | None = None, binary: bool = True
) -> Path:
    """Write ``points [N,3]`` (+ RGB ``colors [N,3]`` uint8) as a PLY with ``x y z red green blue``
    vertices, binary little-endian (default) or ASCII. Atomic."""
    points = np.asarray(points, np.float32).reshape(-1, 3)
    if colors is None:
        colors = np.full(points.shape, 180, np.uint8)
    colors = np.asarray(colors).reshape(-1, 3)
    if colors.shape[0] != points.shape[0]:
        raise ValueError(f"{colors.shape[0]} colours for {points.shape[0]} points")
    vertices = np.empty(len(points), dtype=[(name, "<" + kind) for name, kind in _PLY_PROPERTIES])
    for i, axis in enumerate("xyz"):
        vertices[axis] = points[:, i]
    for i, channel in enumerate(("red", "green", "blue")):
        vertices[channel] = colors[:, i]
    kinds = {"f4": "float", "u1": "uchar"}
    header = [
        "ply",
        f"format {'binary_little_endian' if binary else 'ascii'} 1.0",
        f"element vertex {len(points)}",
    ]
    header += [f"property {kinds[kind]} {name}" for name, kind in _PLY_PROPERTIES] + ["end_header"]
    head = ("\n".join(header) + "\n").encode("ascii")
    if binary:
        body = vertices.tobytes()
    else:
        lines = [
            f"{p[0]:.6g} {p[1]:.6g} {p[2]:.6g} {c[0]} {c[1]} {c[2]}" for p, c in zip(points, colors)
        ]
        body = ("\n".join(lines) + ("\n" if lines else "")).encode("ascii")
    path = Path(path)
    write_bytes_atomic(path, head + body)
    return path


def read_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a vertex-only PLY of ``x y z red green blue`` (as :func:`write_ply` writes it)."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    count = next(int(line.split()[2]) for line in header if line.startswith("element vertex"))
    properties = [tuple(line.split()[1:3]) for line in header if line.startswith("property")]
    expected = [({"f4": "float", "u1": "uchar"}[k], n) for n, k in _PLY_PROPERTIES]
    if properties != expected:
        raise ValueError(f"{path}: unsupported PLY properties {properties}")
    if "format binary_little_endian 1.0" in header:
        dtype = [(name, "<" + kind) for name, kind in _PLY_PROPERTIES]
        vertices = np.frombuffer(data[end:], dtype=dtype, count=count)
        points = np.stack([vertices[a] for a in "xyz"], axis=1)
        colors = np.stack([vertices[c] for c in ("red", "green", "blue")], axis=1)
        return points.astype(np.float32), colors.astype(np.uint8)
    table = np.loadtxt(data[end:].decode("ascii").splitlines(), ndmin=2).reshape(count, 6)
    return table[:, :3].astype(np.float32), table[:, 3:].astype(np.uint8)


def look_rotation(yaw_deg: float = 0.0, pitch_deg: float = 0.0) -> np.ndarray:
    """Rotation ``[3,3]`` turning the camera by ``yaw`` about y and ``pitch`` about x."""
    yaw, pitch = np.deg2rad(yaw_deg), np.deg2rad(pitch_deg)
    ry = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
    rx = np.array(
        [[1, 0, 0], [0, np.cos(pitch), -np.sin(pitch)], [0, np.sin(pitch), np.cos(pitch)]]
    )
    return rx @ ry


def render_points(
    points: np.ndarray,
    colors: np.ndarray,
    size: tuple[int, int] = (480, 640),
    *,
    yaw_deg: float = 30.0,
    pitch_deg: float = -15.0,
    projection: str = "perspective",
    point_size: int = 2,
    center: np.ndarray | None = None,
    extent: float | None = None,
    background: int = 255,
) -> np.ndarray:
    """Picture of a point cloud seen from a camera orbiting its ``center`` (default: the median
    point) by ``yaw``/``pitch``: RGB uint8 ``[H,W,3]``, nearest point wins (z-buffer), each point a
    ``point_size`` square. Pass the same ``center``/``extent`` to render several clouds alike."""
    if projection not in ("perspective", "orthographic"):
        raise ValueError(f"projection must be 'perspective' or 'orthographic', got {projection!r}")
    height, width = size
    image = np.full((height, width, 3), background, np.uint8)
    points = np.asarray(points, np.float64).reshape(-1, 3)
    if len(points) == 0:
        return image
    center = np.median(points, axis=0) if center is None else np.asarray(center, np.float64)
    extent = (
        float(np.percentile(np.linalg.norm(points - center, axis=1), 95))
        if extent is None
        else extent
    )
    extent = max(extent, 1e-9)
    local = (points - center) @ look_rotation(yaw_deg, pitch_deg).T
    distance = 2.5 * extent  # the virtual camera sits this far behind the centre
    z = local[:, 2] + distance
    focal = 0.5 * (min(height, width) - 1) / extent
    if projection == "perspective":  # the centre's depth keeps the orthographic picture size
        scale = focal * distance / np.where(z > 1e-6, z, np.inf)
    else:
        scale = np.full_like(z, focal)
    u = np.round(local[:, 0] * scale + (width - 1) / 2).astype(np.int64)
    v = np.round(local[:, 1] * scale + (height - 1) / 2).astype(np.int64)
    keep = (z > 1e-6) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    return _splat(
        image, u[keep], v[keep], z[keep], np.asarray(colors).reshape(-1, 3)[keep], point_size
    )


def _splat(image, u, v, z, colors, point_size: int) -> np.ndarray:
    height, width = image.shape[:2]
    depth_buffer = np.full(height * width, np.inf)
    owner = np.full(height * width, -1, np.int64)
    order = np.argsort(-z)  # far first, so a nearer point written later wins a pixel
    for du in range(point_size):
        for dv in range(point_size):
            uu, vv = u[order] + du, v[order] + dv
            inside = (uu < width) & (vv < height)
            pixel = vv[inside] * width + uu[inside]
            index, zz = order[inside], z[order][inside]
            nearer = zz < depth_buffer[pixel]
            # numpy fancy assignment keeps the last write per pixel: the nearest, given the order
            depth_buffer[pixel[nearer]] = zz[nearer]
            owner[pixel[nearer]] = index[nearer]
    filled = owner >= 0
    flat = image.reshape(-1, 3)
    flat[filled] = colors[owner[filled]]
    return image
