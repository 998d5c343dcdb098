"""Procedural 3D scenes with exact geometry: the embedded default data (docs/design.md §4).

    >>> from gp2.data.synthetic import render_scene, render_stereo
    >>> s = render_scene(seed=3, height=128, width=128, kind="indoor")
    >>> s["image"].shape, s["depth"].dtype, s["intrinsics"].shape
    ((128, 128, 3), dtype('float32'), (3, 3))

Indoor rooms (walls, floor, ceiling, boxes, cylinders, spheres, slanted panels, a point light) and
outdoor scenes (ground, buildings, objects, the sun, sky at infinity) are ray cast analytically in
vectorised numpy. Depth is z-depth in metres; every valid depth lies in (0.1, 80) m and the sky is
invalid (``inf``). A scene is a pure function of its seed: the same seed gives the same bits on
any machine (only IEEE-exact operations touch per-pixel values). Scene diversity is set by a
``SceneConfig`` (presets ``default`` and ``hard``, fields overridable as keyword arguments).
"""

from __future__ import annotations

from gp2.data.synthetic.render import auto_baseline, render_scene, render_stereo
from gp2.data.synthetic.scenes import (
    FAR_M,
    KINDS,
    NEAR_M,
    SCENE_PRESETS,
    SceneConfig,
    scene_config,
)
from gp2.data.synthetic.textures import TEXTURE_NAMES
from gp2.data.synthetic.writer import make_synthetic

__all__ = [
    "FAR_M",
    "KINDS",
    "NEAR_M",
    "SCENE_PRESETS",
    "TEXTURE_NAMES",
    "SceneConfig",
    "auto_baseline",
    "make_synthetic",
    "render_scene",
    "render_stereo",
    "scene_config",
]
