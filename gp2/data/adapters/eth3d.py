"""ETH3D high-res multi-view, training scenes (evaluation): 454 DSLR images with dense GT depth.

Two adapters, one per layout (docs/design.md §10):

``eth3d``: the paper's protocol. GP² follows MiDaS and scores depth rendered from the clean
point clouds, as the official GP² release ships it (``eth3d.zip``), per scene under ROOT::

    <scene>/images_out/dslr_images_undistorted/DSC_XXXX.JPG   undistorted DSLR images
    <scene>/depth/dslr_images_undistorted/DSC_XXXX.png        uint16 millimetres, 0 = no GT,
                                                              1/4 of the image resolution

As the official code: the image is served at its full resolution (the network input is resized
from it directly), and the GT stays at its 1/4 resolution, where the prediction is upsampled to
and scored (the adapter's ``gt_scale = 4``: each GT side is the image's / 4, rounded down or up,
``gp2.structures.gt_grid_fits``). The release has no calibration: no intrinsics.

``eth3d_raw``: the ETH3D site's own download. NOT the paper's protocol (other images and GT:
its numbers cannot be compared with the paper's). Per scene under ROOT::

    <scene>/images/dslr_images/DSC_XXXX.JPG               the (distorted) DSLR images
    <scene>/ground_truth_depth/dslr_images/DSC_XXXX.JPG   NOT a JPEG: raw little-endian float32,
                                                           row-major, H x W of the image's camera
                                                           (6048 x 4032: 97,542,144 bytes);
                                                           +inf (and 0) = no ground truth
    <scene>/dslr_calibration_jpg/{cameras,images}.txt     COLMAP text, THIN_PRISM_FISHEYE cameras

The depth belongs to the *distorted* images, so image, depth and intrinsics all come from the
``dslr_images`` / ``dslr_calibration_jpg`` pair. The returned K is the pinhole part (fx, fy, cx, cy)
of that camera; its fisheye/thin-prism distortion is not undone, so a point cloud from it is an
approximation near the borders. COLMAP puts the centre of the top-left pixel at (0.5, 0.5); gp2 at
(0, 0), hence the 0.5 px shift of the principal point. The 72 m cap is the protocol table's.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path
from typing import ClassVar, TypeVar

import numpy as np

from gp2.data.adapters._evalbase import (
    EvalDepthDataset,
    Survey,
    guarded,
    pinhole,
    read_exact,
)
from gp2.data.base import RawSample
from gp2.data.io import read_image_rgb, read_png_uint16
from gp2.errors import SampleReadError
from gp2.registry import DATASETS
from gp2.structures import gt_grid_fits

CALIBRATION = "dslr_calibration_jpg"
IMAGE_DIR = Path("images")  # NAME in images.txt is relative to it: dslr_images/DSC_XXXX.JPG
DEPTH_DIR = Path("ground_truth_depth")
RELEASE_IMAGES = Path("images_out") / "dslr_images_undistorted"
RELEASE_DEPTH = Path("depth") / "dslr_images_undistorted"
RELEASE_MM_PER_M = 1000.0
RELEASE_GT_SCALE = 4  # the release's depth has 1/4 of the image's resolution
T = TypeVar("T")
# Images per training scene (Marigold's list; 454 in all).
SCENE_IMAGES = {"courtyard": 38, "delivery_area": 44, "electro": 45, "facade": 76, "kicker": 31,
                "meadow": 15, "office": 26, "pipes": 14, "playground": 38, "relief": 31,
                "relief_2": 31, "terrace": 23, "terrains": 42}  # fmt: skip
# COLMAP models whose first parameters are (f, cx, cy) or (fx, fy, cx, cy).
SINGLE_FOCAL = {"SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL", "SIMPLE_RADIAL_FISHEYE",
                "RADIAL_FISHEYE", "FOV"}  # fmt: skip
TWO_FOCALS = {"PINHOLE", "OPENCV", "OPENCV_FISHEYE", "FULL_OPENCV", "THIN_PRISM_FISHEYE"}


def _data_lines(path: Path) -> list[str]:
    """Lines of a COLMAP text file without its ``#`` comments (empty lines kept: they matter)."""
    return [line for line in path.read_text().splitlines() if not line.startswith("#")]


def read_cameras(path: Path) -> dict[int, tuple[int, int, np.ndarray]]:
    """COLMAP ``cameras.txt``: camera id -> (width, height, K in gp2's pixel convention)."""

    def parse() -> dict[int, tuple[int, int, np.ndarray]]:
        cameras = {}
        for line in _data_lines(path):
            if not line.strip():
                continue
            camera_id, model, width, height, *params = line.split()
            values = [float(p) for p in params]
            if model in TWO_FOCALS:
                fx, fy, cx, cy = values[:4]
            elif model in SINGLE_FOCAL:
                fx, cx, cy = values[:3]
                fy = fx
            else:
                raise ValueError(f"unknown COLMAP camera model {model!r}")
            cameras[int(camera_id)] = (int(width), int(height), pinhole(fx, fy, cx - 0.5, cy - 0.5))
        return cameras

    return guarded(path, "COLMAP cameras", parse)


def read_image_cameras(path: Path) -> dict[str, int]:
    """COLMAP ``images.txt``: image NAME (``dslr_images/DSC_XXXX.JPG``) -> camera id."""

    def parse() -> dict[str, int]:
        names = {}
        # Records are two lines: the pose line, then the (possibly empty) 2-D points line.
        for line in _data_lines(path)[0::2]:
            fields = line.split()
            if len(fields) < 10:
                raise ValueError(f"malformed image line {line!r}")
            names[" ".join(fields[9:])] = int(fields[8])
        return names

    return guarded(path, "COLMAP images", parse)


@functools.lru_cache(maxsize=64)
def _cached(reader: Callable[[Path], T], path: Path) -> T:
    """A scene's calibration, parsed once per process (images.txt can be megabytes)."""
    return reader(path)


def read_raw_depth(path: Path, height: int, width: int) -> np.ndarray:
    """ETH3D raw float32 depth ``[H,W]`` (m); a file of another size is an error."""
    data = read_exact(path, 4 * height * width)
    return np.frombuffer(data, dtype="<f4").reshape(height, width).astype(np.float32)


def scene_of(row: dict[str, str]) -> str:
    """The scene folder a manifest row lives in."""
    return Path(row["depth"]).parts[0]


@DATASETS.register("eth3d")
class ETH3D(EvalDepthDataset):
    """The official GP² release's ETH3D: undistorted images, GT rendered from the clean point
    clouds (uint16 mm PNG at 1/4 resolution); the paper's protocol."""

    name = "eth3d"
    protocol = "eth3d"
    columns = ("image", "depth")
    expected_counts: ClassVar[dict[str, int]] = {"test": sum(SCENE_IMAGES.values())}
    gt_scale = RELEASE_GT_SCALE

    @classmethod
    def survey(cls, root: Path, split: str) -> Survey:
        cls.check_split(split)
        on_disk = {p.parents[2].name for p in root.glob(f"*/{RELEASE_IMAGES.as_posix()}/*.JPG")}
        survey = Survey()
        for scene in sorted(on_disk | set(SCENE_IMAGES)):
            if scene not in on_disk:
                survey.missing.append(f"{root / scene / RELEASE_IMAGES} (scene {scene})")
                continue
            for image in sorted((root / scene / RELEASE_IMAGES).glob("*.JPG")):
                depth = root / scene / RELEASE_DEPTH / f"{image.stem}.png"
                survey.add({"image": image, "depth": depth}, root)
        return survey

    @classmethod
    def row_id(cls, row: dict[str, str]) -> str:
        """``<scene>__DSC_XXXX``."""
        return f"{scene_of(row)}__{Path(row['depth']).stem}"

    def read(self, row: dict[str, str]) -> RawSample:
        depth_path = self.path(row, "depth")
        depth = read_png_uint16(depth_path).astype(np.float32) / RELEASE_MM_PER_M
        image_path = self.path(row, "image")
        image = read_image_rgb(image_path)
        if not gt_grid_fits(image.shape[:2], depth.shape, self.gt_scale):
            raise SampleReadError(
                image_path, f"image {image.shape[:2]} is not {self.gt_scale}x its GT {depth.shape}"
            )
        return {"image": image, "target": depth, "mask": depth > 0}


@DATASETS.register("eth3d_raw")
class ETH3DRaw(EvalDepthDataset):
    """ETH3D training DSLR images (distorted), raw GT depth (m), K from dslr_calibration_jpg:
    the ETH3D site's layout, not the paper's protocol (see the module docstring)."""

    name = "eth3d_raw"
    protocol = "eth3d_raw"
    columns = ("image", "depth", "cameras", "images")
    expected_counts: ClassVar[dict[str, int]] = {"test": sum(SCENE_IMAGES.values())}

    @classmethod
    def survey(cls, root: Path, split: str) -> Survey:
        cls.check_split(split)
        on_disk = {p.parent.parent.name for p in root.glob(f"*/{CALIBRATION}/images.txt")}
        survey = Survey()
        for scene in sorted(on_disk | set(SCENE_IMAGES)):
            calibration = root / scene / CALIBRATION
            if scene not in on_disk:
                survey.missing.append(f"{calibration / 'images.txt'} (scene {scene})")
                continue
            for name in sorted(read_image_cameras(calibration / "images.txt")):
                paths = {
                    "image": root / scene / IMAGE_DIR / name,
                    "depth": root / scene / DEPTH_DIR / name,
                    "cameras": calibration / "cameras.txt",
                    "images": calibration / "images.txt",
                }
                survey.add(paths, root)
        return survey

    @classmethod
    def row_id(cls, row: dict[str, str]) -> str:
        """``<scene>__DSC_XXXX``."""
        scene = Path(row["images"]).parts[0]
        return f"{scene}__{Path(row['depth']).stem}"

    def read(self, row: dict[str, str]) -> RawSample:
        depth_path = self.path(row, "depth")
        scene = Path(row["images"]).parts[0]
        name = Path(row["depth"]).relative_to(Path(scene) / DEPTH_DIR).as_posix()
        image_cameras = _cached(read_image_cameras, self.path(row, "images"))
        cameras = _cached(read_cameras, self.path(row, "cameras"))
        camera_id = image_cameras.get(name)
        if camera_id not in cameras:
            raise SampleReadError(self.path(row, "images"), f"no camera for image {name!r}")
        width, height, intrinsics = cameras[camera_id]
        depth = read_raw_depth(depth_path, height, width)
        image = read_image_rgb(self.path(row, "image"))
        if image.shape[:2] != (height, width):
            raise SampleReadError(
                self.path(row, "image"), f"image {image.shape[:2]}, camera says {height}x{width}"
            )
        return {
            "image": image,
            "target": depth,
            "mask": np.isfinite(depth) & (depth > 0),  # +inf = no ground truth
            "intrinsics": intrinsics.copy(),  # the cached one must not be shared
        }
