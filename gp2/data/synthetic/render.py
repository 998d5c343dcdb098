"""Rendering one scene, or a rectified stereo pair, from its seed (the functions
``gp2.data.synthetic`` exports; see its docstring)."""

from __future__ import annotations

from typing import Any

import numpy as np

from gp2.data.synthetic.renderer import render_view
from gp2.data.synthetic.scenes import (
    SceneConfig,
    sample_scene,
    scene_config,
)


def _config(config: SceneConfig | None, preset: str, overrides: dict[str, Any]) -> SceneConfig:
    if config is not None:
        if overrides or preset != "default":
            raise ValueError("pass either config= or preset=/scene options, not both")
        return config
    return scene_config(preset, **overrides)


def _check_size(height: int, width: int) -> None:
    if int(height) < 2 or int(width) < 2:
        raise ValueError(f"image size must be at least 2x2, got {height}x{width}")


def render_scene(
    seed: int,
    height: int,
    width: int,
    kind: str = "any",
    *,
    config: SceneConfig | None = None,
    preset: str = "default",
    **scene_options: Any,
) -> dict[str, Any]:
    """Render the scene named by ``seed``.

    Args:
        seed: any non-negative int; names the scene (layout, camera, textures, light).
        height, width: image size in pixels.
        kind: ``"indoor"``, ``"outdoor"`` or ``"any"`` (drawn from the seed).
        config / preset / scene_options: scene diversity (see ``SceneConfig``), e.g.
            ``preset="hard"`` or ``num_objects=(10, 20)``.

    Returns:
        ``image`` float32 [H,W,3] RGB in [0,1]; ``depth`` float32 [H,W] z-depth in metres
        (``inf`` where nothing is hit); ``mask`` bool [H,W] (finite depth in (0.1, 80) m);
        ``intrinsics`` float64 [3,3] in pixels (pixel u = centre of column u, 0-based);
        ``normals`` float32 [H,W,3] unit, camera frame (x right, y down, z forward), facing the
        camera, 0 on the sky; ``plane_id`` int64 [H,W] (-1 on curved surfaces and the sky);
        ``kind`` str; ``camera_to_world`` float64 [4,4].
    """
    _check_size(height, width)
    cfg = _config(config, preset, scene_options)
    scene, camera = sample_scene(seed, int(height), int(width), kind, cfg)
    out = render_view(scene, camera, int(height), int(width), cfg.shadows)
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = camera.rotation, camera.position
    out.update(intrinsics=camera.intrinsics.copy(), kind=scene.kind, camera_to_world=pose)
    return out


def auto_baseline(depth: np.ndarray, mask: np.ndarray, focal_px: float, width: int) -> float:
    """A stereo baseline (metres) that puts the near (5th-percentile) depth at a disparity of
    ~8 % of the image width, as in consumer stereo and 3D films."""
    near = float(np.percentile(depth[mask], 5)) if mask.any() else 1.0
    return 0.08 * width * near / focal_px


def render_stereo(
    seed: int,
    height: int,
    width: int,
    baseline: float | None = None,
    kind: str = "any",
    *,
    config: SceneConfig | None = None,
    preset: str = "default",
    **scene_options: Any,
) -> dict[str, Any]:
    """``render_scene`` plus a rectified right view ``baseline`` metres to the right.

    ``baseline=None`` picks one from the scene (``auto_baseline``). Adds ``right`` (float32
    [H,W,3]), ``right_depth``, ``right_mask``, ``baseline`` (metres) and ``disparity``: the exact
    left disparity ``f_x * B / z`` in pixels (0 on the sky), float32 [H,W]; a left pixel ``u``
    sees the same point as right pixel ``u - disparity``.
    """
    _check_size(height, width)
    cfg = _config(config, preset, scene_options)
    scene, camera = sample_scene(seed, int(height), int(width), kind, cfg)
    left = render_view(scene, camera, int(height), int(width), cfg.shadows)
    focal = float(camera.intrinsics[0, 0])
    if baseline is None:
        baseline = auto_baseline(left["depth"], left["mask"], focal, int(width))
    if not baseline > 0:
        raise ValueError(f"baseline must be positive metres, got {baseline}")
    right = render_view(
        scene, camera.shifted(float(baseline)), int(height), int(width), cfg.shadows
    )
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = camera.rotation, camera.position
    with np.errstate(divide="ignore"):
        disparity = (focal * baseline / left["depth"].astype(np.float64)).astype(np.float32)
    left.update(
        intrinsics=camera.intrinsics.copy(), kind=scene.kind, camera_to_world=pose,
        right=right["image"], right_depth=right["depth"], right_mask=right["mask"],
        baseline=float(baseline), disparity=disparity,
    )  # fmt: skip
    return left
