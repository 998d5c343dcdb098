"""Random scene layouts (indoor rooms, outdoor streets), cameras and the knobs of their diversity.

World frame: metres, z up. Camera frame: x right, y down, z forward (as ``gp2.geometry``).
Everything random is drawn from one ``numpy.random.Generator`` seeded by the scene seed, in a
fixed order, so a seed names one scene on every machine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

import numpy as np

from gp2.data.synthetic.shapes import Box, Cylinder, Ground, Panel, Room, Shape, Sphere, cross
from gp2.data.synthetic.textures import NOISE_PERIOD, TEXTURE_NAMES, Material, random_rotation

KINDS = ("indoor", "outdoor")
NEAR_M, FAR_M = 0.1, 80.0  # every valid depth lies strictly between these
SUN_DISTANCE_M = 1.0e4


@dataclass(frozen=True)
class SceneConfig:
    """Knobs of scene diversity (ranges are inclusive ``(low, high)``).

    Attributes:
        num_objects: objects (boxes, cylinders, spheres, slanted panels) per scene.
        num_buildings: buildings per outdoor scene.
        object_size_m: typical object extent in metres (outdoor objects are 1-3x larger).
        textures: texture kinds to draw from (see ``textures.TEXTURE_NAMES``).
        texture_frequency: texture frequency in cycles per metre, drawn log-uniformly.
        plain_fraction: probability that a surface is untextured (hard for stereo, as in life).
        face_materials: give every box face its own material (texture edges off geometry edges).
        hfov_deg: horizontal field of view in degrees.
        shadows: cast shadows from the scene's light.
    """

    num_objects: tuple[int, int] = (4, 10)
    num_buildings: tuple[int, int] = (3, 10)
    object_size_m: tuple[float, float] = (0.25, 1.2)
    textures: tuple[str, ...] = tuple(t for t in TEXTURE_NAMES if t != "plain")
    texture_frequency: tuple[float, float] = (0.5, 6.0)
    plain_fraction: float = 0.1
    face_materials: bool = False
    hfov_deg: tuple[float, float] = (40.0, 100.0)
    shadows: bool = True

    def __post_init__(self) -> None:
        unknown = [t for t in self.textures if t not in TEXTURE_NAMES]
        if unknown or not self.textures:
            raise ValueError(f"textures must be a non-empty subset of {TEXTURE_NAMES}: {unknown}")
        for name in ("num_objects", "num_buildings", "object_size_m", "texture_frequency"):
            low, high = getattr(self, name)
            if not 0 <= low <= high:
                raise ValueError(f"{name} must be (low, high) with 0 <= low <= high")
        if not 0 < self.hfov_deg[0] <= self.hfov_deg[1] < 170:
            raise ValueError(f"hfov_deg must lie in (0, 170), got {self.hfov_deg}")
        if not 0.0 <= self.plain_fraction <= 1.0:
            raise ValueError(f"plain_fraction must be in [0, 1], got {self.plain_fraction}")


SCENE_PRESETS: dict[str, SceneConfig] = {
    "default": SceneConfig(),
    # Harder scenes for ablations where a small model must not saturate: more clutter, texture
    # edges that do not follow geometry, more frequencies and untextured surfaces.
    # Sparse rooms and a narrow field of view: structure a small CPU model learns within a few
    # thousand steps, so the UTS/UTSS comparison is not drowned by structural error.
    "simple": SceneConfig(num_objects=(0, 2), num_buildings=(2, 5), hfov_deg=(55.0, 70.0)),
    "hard": SceneConfig(
        num_objects=(8, 20),
        num_buildings=(6, 16),
        object_size_m=(0.1, 1.6),
        texture_frequency=(0.25, 16.0),
        plain_fraction=0.2,
        face_materials=True,
    ),
}


def scene_config(preset: str = "default", **overrides) -> SceneConfig:
    """The preset ``preset`` with fields replaced by ``overrides`` (lists become tuples)."""
    if preset not in SCENE_PRESETS:
        raise KeyError(f"unknown scene preset {preset!r}; known: {sorted(SCENE_PRESETS)}")
    names = {f.name for f in fields(SceneConfig)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise TypeError(f"unknown scene option(s) {unknown}; known: {sorted(names)}")
    clean = {k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()}
    return replace(SCENE_PRESETS[preset], **clean)


@dataclass
class Camera:
    """Pinhole camera: ``intrinsics`` [3,3] in pixels, ``rotation`` camera-to-world [3,3] (columns:
    right, down, forward), ``position`` [3] in metres."""

    intrinsics: np.ndarray
    rotation: np.ndarray
    position: np.ndarray

    def shifted(self, right_m: float) -> Camera:
        """The same camera moved ``right_m`` metres along its own x axis (a rectified pair)."""
        return Camera(self.intrinsics, self.rotation, self.position + right_m * self.rotation[:, 0])


@dataclass
class Scene:
    """Shapes, their materials and the light of one scene."""

    kind: str
    shapes: list[Shape]
    materials: list[Material]
    noise_table: np.ndarray
    light_position: np.ndarray
    light_colour: np.ndarray
    light_falloff_m: float  # point lights dim as 1 / (1 + (r / falloff)^2); inf = sun
    ambient: float
    sky_horizon: np.ndarray = field(default_factory=lambda: np.ones(3))
    sky_zenith: np.ndarray = field(default_factory=lambda: np.ones(3))
    haze_m: float = math.inf  # outdoor aerial perspective: half the sky colour at this distance


def sample_camera(
    rng: np.random.Generator,
    height: int,
    width: int,
    position: np.ndarray,
    pitch_deg: tuple[float, float],
    hfov_deg: tuple[float, float],
    look_at_xy: np.ndarray | None = None,
) -> Camera:
    """A random pinhole camera at ``position``: yaw uniform (or within 60 degrees of the
    direction to ``look_at_xy``), pitch in ``pitch_deg`` (degrees, up positive), roll within
    +/- 8 degrees, horizontal field of view in ``hfov_deg``."""
    hfov = math.radians(float(rng.uniform(*hfov_deg)))
    focal = width / (2.0 * math.tan(hfov / 2.0))
    cx = (width - 1) / 2.0 + float(rng.uniform(-0.02, 0.02)) * width
    cy = (height - 1) / 2.0 + float(rng.uniform(-0.02, 0.02)) * height
    yaw = float(rng.uniform(0.0, 2.0 * math.pi))
    if look_at_xy is not None:
        dx, dy = float(look_at_xy[0] - position[0]), float(look_at_xy[1] - position[1])
        yaw = math.atan2(dy, dx) + (yaw - math.pi) / 3.0
    pitch = math.radians(float(rng.uniform(*pitch_deg)))
    roll = math.radians(float(rng.uniform(-8.0, 8.0)))
    forward = np.array(
        [math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), math.sin(pitch)]
    )
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    down = cross(forward, right)
    right, down = (
        math.cos(roll) * right + math.sin(roll) * down,
        math.cos(roll) * down - math.sin(roll) * right,
    )
    k = np.array([[focal, 0.0, cx], [0.0, focal, cy], [0.0, 0.0, 1.0]])
    return Camera(k, np.stack([right, down, forward], axis=1), np.asarray(position, float))


class _Builder:
    """Collects shapes, materials and plane ids while a scene is drawn."""

    def __init__(self, rng: np.random.Generator, look: np.random.Generator, config: SceneConfig):
        self.rng, self.look, self.config = rng, look, config
        self.shapes: list[Shape] = []
        self.materials: list[Material] = []
        self.num_planes = 0

    def material(self, frequency_scale: float = 1.0) -> int:
        """A new random material; returns its index. One draw of 12 uniforms and 4 normals
        (rng calls dominate scene sampling)."""
        cfg = self.config
        u = self.look.random(12)
        kind = cfg.textures[min(int(u[0] * len(cfg.textures)), len(cfg.textures) - 1)]
        if u[1] < cfg.plain_fraction:
            kind = "plain"
        low, high = math.log(cfg.texture_frequency[0]), math.log(cfg.texture_frequency[1])
        freq = math.exp(low + (high - low) * float(u[2])) * frequency_scale
        colour_a = 0.08 + 0.87 * u[3:6]
        colour_b = np.clip(colour_a * (0.2 + 0.6 * u[6]) - 0.2 + 0.6 * u[7:10], 0.0, 1.0)
        offset = NOISE_PERIOD * np.array([u[10], u[11], u[0]])
        rotation = random_rotation(self.look)
        self.materials.append(Material(kind, freq, rotation, offset, colour_a, colour_b))
        return len(self.materials) - 1

    def planes(self, count: int) -> tuple[int, ...]:
        ids = tuple(range(self.num_planes, self.num_planes + count))
        self.num_planes += count
        return ids

    def face_materials(self, count: int) -> tuple[int, ...]:
        if self.config.face_materials:
            return tuple(self.material() for _ in range(count))
        return (self.material(),) * count

    def add_object(self, centre_xy: np.ndarray, size: float, floor_z: float = 0.0) -> None:
        """One random object standing near ``centre_xy`` (boxes, cylinders, spheres, panels)."""
        rng = self.rng
        kind = ("box", "box", "cylinder", "sphere", "panel")[int(rng.integers(5))]
        x, y = float(centre_xy[0]), float(centre_xy[1])
        if kind == "box":
            half = rng.uniform(0.3, 1.0, 3) * size / 2
            centre = np.array([x, y, floor_z + half[2]])
            yaw = float(rng.uniform(0, math.pi))
            shape: Shape = Box(
                self.face_materials(6), self.planes(6), centre=centre, half=half, yaw=yaw
            )
        elif kind == "cylinder":
            radius, height = rng.uniform(0.15, 0.5) * size, rng.uniform(0.4, 1.5) * size
            lift = float(rng.uniform(0, size)) if rng.uniform() < 0.2 else 0.0
            base = np.array([x, y, floor_z + lift])
            top, bottom = self.planes(2)
            shape = Cylinder(
                self.face_materials(3), (-1, top, bottom), base=base, radius=radius, height=height
            )
        elif kind == "sphere":
            radius = float(rng.uniform(0.2, 0.5)) * size
            lift = float(rng.uniform(0, 2 * size)) if rng.uniform() < 0.3 else 0.0
            centre = np.array([x, y, floor_z + radius + lift])
            shape = Sphere((self.material(),), (-1,), centre=centre, radius=radius)
        else:
            rotation = random_rotation(rng)
            half_u, half_v = rng.uniform(0.3, 0.8, 2) * size
            centre = np.array([x, y, floor_z + float(rng.uniform(0.3, 1.5)) * size])
            shape = Panel(
                (self.material(),), self.planes(1), centre=centre, axis_u=rotation[:, 0],
                axis_v=rotation[:, 1], half_u=float(half_u), half_v=float(half_v),
            )  # fmt: skip
        self.shapes.append(shape)


def _clear_of(shape: Shape, point: np.ndarray, margin_m: float) -> bool:
    bound = shape.bound()
    if bound is None:
        return True
    centre, radius = bound
    return float(np.sqrt(np.sum((centre - point) ** 2))) > radius + margin_m


def _view_angle(rng: np.random.Generator, camera: Camera, in_view: float) -> float:
    """A ground-plane direction (radians): inside the camera's horizontal field of view with
    probability ``in_view`` (so that most objects are seen), else anywhere (shadows, clutter)."""
    forward = camera.rotation[:, 2]
    yaw = math.atan2(float(forward[1]), float(forward[0]))
    half_fov = math.atan(camera.intrinsics[0, 2] / camera.intrinsics[0, 0]) + math.radians(10)
    spread = float(rng.uniform(-1.0, 1.0))
    if rng.uniform() < in_view:
        return yaw + spread * half_fov
    return yaw + spread * math.pi


def _add_objects(b: _Builder, count: int, draw_xy, size_scale: float, camera_xyz: np.ndarray):
    for _ in range(count):
        for _attempt in range(8):
            size = float(b.rng.uniform(*b.config.object_size_m)) * size_scale
            b.add_object(draw_xy(), size)
            if _clear_of(b.shapes[-1], camera_xyz, 0.45):
                break
            b.shapes.pop()


def sample_indoor(rng, look, config: SceneConfig, height: int, width: int):
    """A room (walls, floor, ceiling) with objects and a point light; returns (scene, camera).
    ``rng`` draws the geometry, ``look`` the appearance (textures, light colours)."""
    b = _Builder(rng, look, config)
    size = np.array([rng.uniform(3.0, 10.0), rng.uniform(3.0, 10.0), rng.uniform(2.4, 4.0)])
    wall, floor, ceiling = b.material(), b.material(), b.material()
    walls = (
        (wall, wall, wall, wall) if look.uniform() < 0.6 else tuple(b.material() for _ in range(4))
    )
    b.shapes.append(Room((*walls, floor, ceiling), b.planes(6), low=np.zeros(3), high=size))
    eye = np.array(
        [
            rng.uniform(0.6, size[0] - 0.6),
            rng.uniform(0.6, size[1] - 0.6),
            rng.uniform(0.8, min(2.0, size[2] - 0.4)),
        ]
    )
    camera = sample_camera(rng, height, width, eye, (-40.0, 10.0), config.hfov_deg, size[:2] / 2)
    num = int(rng.integers(config.num_objects[0], config.num_objects[1] + 1))

    def draw_xy() -> np.ndarray:
        angle, dist = _view_angle(rng, camera, 0.75), float(rng.uniform(1.2, 7.0))
        xy = eye[:2] + dist * np.array([math.cos(angle), math.sin(angle)])
        return np.clip(xy, 0.3, size[:2] - 0.3)

    _add_objects(b, num, draw_xy, 1.0, eye)
    light = np.array(
        [
            rng.uniform(0.3, size[0] - 0.3),
            rng.uniform(0.3, size[1] - 0.3),
            size[2] - rng.uniform(0.1, 0.5),
        ]
    )
    scene = Scene(
        "indoor", b.shapes, b.materials, look.uniform(size=NOISE_PERIOD**3).astype(np.float32),
        light, light_colour=look.uniform(0.85, 1.0, 3), light_falloff_m=float(look.uniform(2, 6)),
        ambient=float(look.uniform(0.12, 0.35)),
    )  # fmt: skip
    return scene, camera


def sample_outdoor(rng, look, config: SceneConfig, height: int, width: int):
    """Ground, buildings, objects, sky at infinity and the sun; returns (scene, camera)."""
    b = _Builder(rng, look, config)
    ground_radius = 60.0
    b.shapes.append(Ground((b.material(0.5),), b.planes(1), radius=ground_radius))
    eye = np.array([0.0, 0.0, math.exp(float(rng.uniform(math.log(1.2), math.log(12.0))))])
    camera = sample_camera(rng, height, width, eye, (-30.0, 5.0), config.hfov_deg)
    for _ in range(int(rng.integers(config.num_buildings[0], config.num_buildings[1] + 1))):
        half = np.array([rng.uniform(2.0, 8.0), rng.uniform(2.0, 8.0), rng.uniform(1.5, 15.0)])
        reach = float(np.hypot(half[0], half[1]))
        near, far = reach + 6.0, max(reach + 6.0, ground_radius - 2.0 - reach)
        dist = near + (far - near) * math.sqrt(float(rng.uniform()))  # uniform over the area
        angle = _view_angle(rng, camera, 0.5)
        centre = np.array([dist * math.cos(angle), dist * math.sin(angle), half[2]])
        yaw = float(rng.uniform(0, math.pi))
        b.shapes.append(Box(b.face_materials(6), b.planes(6), centre=centre, half=half, yaw=yaw))

    def draw_xy() -> np.ndarray:
        dist, angle = float(rng.uniform(2.0, 30.0)), _view_angle(rng, camera, 0.8)
        return np.array([dist * math.cos(angle), dist * math.sin(angle)])

    num = int(rng.integers(config.num_objects[0], config.num_objects[1] + 1))
    _add_objects(b, num, draw_xy, float(rng.uniform(1.0, 3.0)), eye)
    elevation, azimuth = (
        math.radians(float(rng.uniform(15, 70))),
        float(rng.uniform(0, 2 * math.pi)),
    )
    sun = SUN_DISTANCE_M * np.array(
        [
            math.cos(elevation) * math.cos(azimuth),
            math.cos(elevation) * math.sin(azimuth),
            math.sin(elevation),
        ]
    )
    horizon = look.uniform(0.7, 0.95, 3)
    scene = Scene(
        "outdoor", b.shapes, b.materials, look.uniform(size=NOISE_PERIOD**3).astype(np.float32),
        sun, light_colour=look.uniform(0.9, 1.0, 3), light_falloff_m=math.inf,
        ambient=float(look.uniform(0.2, 0.4)), sky_horizon=horizon,
        sky_zenith=horizon * np.array([0.45, 0.6, 0.95]) * look.uniform(0.8, 1.0),
        haze_m=float(look.uniform(80.0, 400.0)),
    )  # fmt: skip
    return scene, camera


def sample_scene(seed: int, height: int, width: int, kind: str, config: SceneConfig):
    """The scene and camera named by ``seed`` (``kind``: indoor | outdoor | any)."""
    if kind not in (*KINDS, "any"):
        raise ValueError(f"kind must be one of {(*KINDS, 'any')}, got {kind!r}")
    # Two streams, so that appearance options (textures, colours) never move the geometry.
    rng, look = (np.random.default_rng(s) for s in np.random.SeedSequence(int(seed)).spawn(2))
    if kind == "any":
        kind = KINDS[int(rng.integers(len(KINDS)))]
    sampler = sample_indoor if kind == "indoor" else sample_outdoor
    return sampler(rng, look, config, height, width)
