"""Analytic ray casting of a ``Scene``: z-buffer, normals, plane ids, textures, Lambert + shadows.

Primary rays are cast per shape only through the pixels inside the shape's projected bounding
sphere, which keeps a scene at 128x128 to a few milliseconds. Shadows are exact rays towards the
light, tested against the occluders whose bounding-sphere cone from the light contains the point.
"""

from __future__ import annotations

import math

import numpy as np

from gp2.data.synthetic.scenes import FAR_M, NEAR_M, Camera, Scene
from gp2.data.synthetic.shapes import dot
from gp2.data.synthetic.textures import texture_albedo, value_noise

RAY_DTYPE = np.float32


def camera_rays(camera: Camera, height: int, width: int) -> np.ndarray:
    """World directions ``[3, H, W]`` through pixel centres with camera-frame z = 1 (so the ray
    parameter is z-depth); pixel ``u`` is the centre of column ``u``, 0-based."""
    k, r = camera.intrinsics, camera.rotation
    x = (np.arange(width, dtype=np.float64) - k[0, 2]) / k[0, 0]
    y = (np.arange(height, dtype=np.float64) - k[1, 2]) / k[1, 1]
    x, y = x[None, :], y[:, None]
    rays = np.stack([x * r[i, 0] + y * r[i, 1] + r[i, 2] for i in range(3)])
    return rays.astype(RAY_DTYPE)


CLIP_NEAR_M = 1e-3  # no surface comes this close to a camera (objects keep 0.45 m clear)


def _clip_to_front(cam: np.ndarray) -> np.ndarray:
    """Camera-frame points ``[N,3]`` whose hull is the part of their hull with z >= near:
    the points in front, plus where each segment between a front and a back point crosses."""
    z = cam[:, 2]
    front, back = cam[z >= CLIP_NEAR_M], cam[z < CLIP_NEAR_M]
    if not len(back):
        return front
    f, b = front[:, None, :], back[None, :, :]
    w = (CLIP_NEAR_M - f[..., 2:]) / (b[..., 2:] - f[..., 2:])
    return np.concatenate([front, (f + w * (b - f)).reshape(-1, 3)])


def _screen_rect(hull: np.ndarray | None, camera: Camera, height: int, width: int):
    """Pixel rectangle ``(v0, v1, u0, u1)`` holding the projection of the part of a convex hull
    ``[N,3]`` (world) in front of the camera; ``None`` when nothing of it can be on screen."""
    if hull is None:
        return 0, height, 0, width
    cam = (hull - camera.position) @ camera.rotation  # rows: camera-frame points
    if cam[:, 2].max() < CLIP_NEAR_M:
        return None
    cam = _clip_to_front(cam)
    k = camera.intrinsics
    us = k[0, 0] * cam[:, 0] / cam[:, 2] + k[0, 2]
    vs = k[1, 1] * cam[:, 1] / cam[:, 2] + k[1, 2]
    u0, u1 = max(0, math.floor(us.min())), min(width, math.ceil(us.max()) + 1)
    v0, v1 = max(0, math.floor(vs.min())), min(height, math.ceil(vs.max()) + 1)
    if u0 >= u1 or v0 >= v1:
        return None
    return v0, v1, u0, u1


def cast(scene: Scene, camera: Camera, rays: np.ndarray):
    """Nearest hit per pixel: z-depth ``[H,W]`` (inf = miss), shape index and face ``[H,W]``."""
    _, height, width = rays.shape
    depth = np.full((height, width), np.inf, RAY_DTYPE)
    shape_index = np.full((height, width), -1, np.int64)
    face = np.zeros((height, width), np.int64)
    origin = camera.position.astype(RAY_DTYPE).reshape(3, 1, 1)
    for i, shape in enumerate(scene.shapes):
        rect = _screen_rect(shape.hull(), camera, height, width)
        if rect is None:
            continue
        v0, v1, u0, u1 = rect
        t, f = shape.hit(origin, rays[:, v0:v1, u0:u1])
        sub_depth = depth[v0:v1, u0:u1]
        closer = t < sub_depth
        sub_depth[closer] = t[closer]
        shape_index[v0:v1, u0:u1][closer] = i
        face[v0:v1, u0:u1][closer] = f[closer]
    return depth, shape_index, face


def gather(a: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``a[:, idx]`` for ``[C, N]`` arrays and sorted unique ``idx`` (``np.take`` is ~5x faster
    than fancy indexing; taking every column is the array itself)."""
    return a if idx.size == a.shape[1] else np.take(a, idx, axis=1)


def scatter(dst: np.ndarray, idx: np.ndarray, src) -> None:
    """``dst[:, idx] = src`` for sorted unique ``idx``, row by row (~3x faster than 2-D fancy
    assignment)."""
    every = idx.size == dst.shape[1]
    for k in range(dst.shape[0]):
        if every:
            dst[k] = src[k]
        else:
            dst[k][idx] = src[k]


def _segments(labels: np.ndarray):
    """``(label, indices)`` for every non-negative label present in a flat int array."""
    counts = np.bincount(labels + 1)
    for label in np.flatnonzero(counts[1:]):
        yield int(label), np.flatnonzero(labels == label)


def surface_attributes(scene: Scene, points, dirs, shape_index, face):
    """Per hit pixel (flat): unit world normals facing the ray ``[3,M]``, plane ids, materials."""
    normals = np.empty_like(points)
    plane_id = np.empty(shape_index.shape, np.int64)
    material = np.empty(shape_index.shape, np.int64)
    for i, idx in _segments(shape_index):
        shape, f = scene.shapes[i], face[idx]
        scatter(normals, idx, shape.normal(gather(points, idx), f))
        plane_id[idx] = np.asarray(shape.plane_ids)[f]
        material[idx] = np.asarray(shape.materials)[f]
    normals *= np.where(dot(normals, dirs) > 0, -1.0, 1.0).astype(normals.dtype)
    return normals, plane_id, material


def shadow_visibility(scene: Scene, points, shape_index) -> np.ndarray:
    """1 where the light reaches a surface point ``[3,M]``, 0 where an occluder blocks it."""
    to_light = scene.light_position.astype(points.dtype)[:, None] - points
    dist = np.sqrt(dot(to_light, to_light))
    towards = to_light / dist
    visible = np.ones(points.shape[1], points.dtype)
    for j, shape in enumerate(scene.shapes):
        bound = shape.bound()
        if not shape.occluder or bound is None:
            continue
        centre, radius = bound
        w = centre - scene.light_position
        w_len = float(np.sqrt(dot(w, w)))
        cos_cone = math.sqrt(max(0.0, 1.0 - (radius / w_len) ** 2)) if w_len > radius else -1.0
        # Cheap cone test first (is the point behind the occluder's bounding sphere, seen from
        # the light?), the rest only on its candidates.
        candidates = np.flatnonzero(dot(towards, (-w / w_len).tolist()) >= cos_cone)
        keep = (dist[candidates] > w_len - radius) & (shape_index[candidates] != j)
        candidates = candidates[keep & (visible[candidates] > 0)]
        if candidates.size:
            t, _ = shape.hit(gather(points, candidates), gather(to_light, candidates))
            visible[candidates[t < 1.0]] = 0.0
    return visible


def sky_colour(scene: Scene, dirs: np.ndarray, clouds: bool = True) -> np.ndarray:
    """RGB ``[3,M]`` of the sky along (unnormalised) world directions ``[3,M]``."""
    elevation = np.clip(dirs[2] / np.sqrt(dot(dirs, dirs)), 0.0, 1.0)
    base = scene.sky_horizon[:, None] + (scene.sky_zenith - scene.sky_horizon)[:, None] * elevation
    if not clouds:
        return base
    cover = value_noise(dirs / np.maximum(np.abs(dirs[2]), 0.05) * 0.6, scene.noise_table)
    return base + (1.0 - base) * (0.5 * np.clip(cover - 0.5, 0.0, 1.0))


def shade(scene: Scene, points, normals, material, shape_index, footprint_m, shadows: bool):
    """Lambertian RGB ``[3,M]``: textured albedo x (ambient + direct x cosine x shadow);
    ``footprint_m`` is the pixel size in metres at each point (texture anti-aliasing)."""
    albedo = np.zeros_like(points)
    for m, idx in _segments(material):
        foot = gather(footprint_m[None], idx)[0]
        colour = texture_albedo(scene.materials[m], gather(points, idx), scene.noise_table, foot)
        scatter(albedo, idx, colour)
    to_light = scene.light_position.astype(points.dtype)[:, None] - points
    dist2 = dot(to_light, to_light)
    cosine = np.maximum(dot(normals, to_light) / np.sqrt(dist2), 0.0)
    if math.isfinite(scene.light_falloff_m):
        cosine = cosine / (1.0 + dist2 / scene.light_falloff_m**2)
    if shadows:
        cosine = cosine * shadow_visibility(scene, points, shape_index)
    light = scene.ambient + (1.0 - scene.ambient) * cosine
    return albedo * light * scene.light_colour[:, None]


def render_view(scene: Scene, camera: Camera, height: int, width: int, shadows: bool = True):
    """Image, z-depth, camera-frame normals and plane ids of one view (numpy, float32/int64)."""
    rays = camera_rays(camera, height, width)
    depth, shape_index, face = cast(scene, camera, rays)
    hit = np.flatnonzero(np.isfinite(depth))
    dirs = rays.reshape(3, -1)
    dirs_hit, t = gather(dirs, hit), gather(depth.reshape(1, -1), hit)[0]
    points = camera.position.astype(RAY_DTYPE)[:, None] + t * dirs_hit
    idx_hit = gather(shape_index.reshape(1, -1), hit)[0]
    face_hit = gather(face.reshape(1, -1), hit)[0]
    normals_w, plane_hit, material = surface_attributes(scene, points, dirs_hit, idx_hit, face_hit)
    footprint_m = t * (1.0 / float(camera.intrinsics[0, 0]))
    colour = shade(scene, points, normals_w, material, idx_hit, footprint_m, shadows)
    if math.isfinite(scene.haze_m):
        ray_len = t * np.sqrt(dot(dirs_hit, dirs_hit))
        haze = ray_len / (ray_len + scene.haze_m)
        colour = colour + (sky_colour(scene, dirs_hit, clouds=False) - colour) * haze
    image = np.empty((3, height * width), np.float32)
    scatter(image, hit, colour)
    miss = np.flatnonzero(~np.isfinite(depth.reshape(-1)))
    if miss.size:
        scatter(image, miss, sky_colour(scene, gather(dirs, miss)))
    r = camera.rotation
    normals = np.zeros((3, height * width), np.float32)
    camera_normals = [r[0, i] * normals_w[0] + r[1, i] * normals_w[1] + r[2, i] * normals_w[2]
                      for i in range(3)]  # fmt: skip
    scatter(normals, hit, camera_normals)  # camera frame = R^T world
    plane_id = np.full(height * width, -1, np.int64)
    scatter(plane_id[None], hit, plane_hit[None])
    return {
        "image": np.ascontiguousarray(np.clip(image, 0.0, 1.0).T.reshape(height, width, 3)),
        "depth": depth.astype(np.float32),
        "mask": np.isfinite(depth) & (depth > NEAR_M) & (depth < FAR_M),
        "normals": np.ascontiguousarray(normals.T.reshape(height, width, 3)),
        "plane_id": plane_id.reshape(height, width),
    }
