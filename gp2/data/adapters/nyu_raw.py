"""NYU Depth v2 raw dump (training, metric): Kinect frames registered to RGB as the toolbox does.

Layout of the per-scene raw zips as extracted (docs/design.md §10)::

    <root>/<scene>_<NNNN>[a-z]/d-<timestamp>-<k>.pgm    11-bit Kinect disparity, 16-bit PGM
    <root>/<scene>_<NNNN>[a-z]/r-<timestamp>-<k>.ppm    RGB 640 x 480
    <root>/<scene>_<NNNN>[a-z]/a-<timestamp>-<k>.dump, INDEX.txt

``scan`` pairs every depth frame with the nearest RGB frame in time through a monotone pointer
(toolbox ``get_synched_frames.m``). ``read`` follows ``project_depth_map.m``: the PGM bytes are
swapped (the Kinect wrote little-endian data under a big-endian PGM header), the depth and RGB
images are undistorted, raw values < 600 after undistortion or next to a 2047 (no return) are
invalid, ``z = 351.3 / (1092.5 - raw)`` metres in [0, 10], each depth pixel is moved to the RGB
camera with the factory extrinsics and z-buffered (nearest wins, value = depth-camera z, as the
toolbox). Depth at the 10 m clip or missing is masked. Intrinsics are the RGB camera's.
Pixel coordinates are 0-based (the calibration's OpenCV convention; the MATLAB toolbox applies
the same numbers to 1-based pixels, a ~0.1 px difference in the registration).

Split ``train`` = every scene folder, minus the scenes listed (one per line) in an optional
``<root>/exclude_scenes.txt``: put the labeled set's test scenes there so that an ablation
trained on raw frames is not evaluated on its own rooms. ``all`` ignores that file.

UTS-ratio ablation (paper §5): the base class converts per sample, e.g.
``build_dataset("nyu_raw", root, "train", uts_ratio=0.2, part="all")`` serves a seeded 20 % of
the samples as UTS (depth x random scale) and the rest as UTSS (``a/d + b``);
``part="uts"`` keeps only the UTS share (the UTS-only baseline on the same data) and
``supervision="uts"|"utss"`` converts every sample.
"""

from __future__ import annotations

import functools
import re
from pathlib import Path

import cv2
import numpy as np

from gp2.data.base import DepthDataset, RawSample
from gp2.errors import SampleReadError
from gp2.registry import DATASETS
from gp2.structures import Supervision, TargetKind

# camera_params.m of the NYU Depth v2 toolbox.
K_RGB = np.array(
    [
        [5.1885790117450188e02, 0, 3.2558244941119034e02],
        [0, 5.1946961112127485e02, 2.5373616633400465e02],
        [0, 0, 1],
    ]
)
DIST_RGB = np.array(
    [
        2.0796615318809061e-01,
        -5.8613825163911781e-01,
        7.2231363135888329e-04,
        1.0479627195765181e-03,
        4.9856986684705107e-01,
    ]
)
K_DEPTH = np.array(
    [
        [5.8262448167737955e02, 0, 3.1304475870804731e02],
        [0, 5.8269103270988637e02, 2.3844389626620386e02],
        [0, 0, 1],
    ]
)
DIST_DEPTH = np.array(
    [
        -9.9897236553084481e-02,
        3.9065324602765344e-01,
        1.9290592870229277e-03,
        -1.9422022475975055e-03,
        -5.1031725053400578e-01,
    ]
)
_R_LISTED = -np.array(
    [9.9997798940829263e-01, 5.0518419386157446e-03, 4.3011152014118693e-03,
     -5.0359919480810989e-03, 9.9998051861143999e-01, -3.6879781309514218e-03,
     -4.3196624923060242e-03, 3.6662365748484798e-03, 9.9998394948385538e-01]
)  # fmt: skip
# R = inv(reshape(R, [3 3])') with MATLAB's column-major reshape; T = [t_x; t_z; t_y].
R_DEPTH_TO_RGB = np.linalg.inv(_R_LISTED.reshape(3, 3, order="F").T)
T_DEPTH_TO_RGB = np.array([2.5031875059141302e-02, -2.9342312935846411e-04, 6.6238747008330102e-04])
DEPTH_PARAM_1, DEPTH_PARAM_2 = 351.3, 1092.5
MAX_DEPTH_M = 10.0
HEIGHT, WIDTH = 480, 640
MIN_RAW = 600
FRAME_RE = re.compile(r"^([dr])-(\d+(?:\.\d+)?)-.*\.(pgm|ppm)$")


def read_netpbm(path: str | Path, little_endian_16bit: bool = False) -> np.ndarray:
    """A binary PGM (P5) or PPM (P6) as uint8/uint16 [H,W] or [H,W,3].

    ``little_endian_16bit`` reads 16-bit samples in the byte order the NYU Kinect dumps use,
    i.e. the toolbox's ``swapbytes`` of a standard (big-endian) PGM read.
    """
    path = Path(path)
    if not path.is_file():
        raise SampleReadError(path, "file does not exist")
    data = path.read_bytes()
    tokens, pos = [], 0
    while len(tokens) < 4:
        match = re.compile(rb"\s*(#[^\n]*\n\s*)*(\S+)").match(data, pos)
        if match is None:
            raise SampleReadError(path, "truncated or malformed netpbm header")
        tokens.append(match.group(2))
        pos = match.end()
    magic, width, height, maxval = tokens[0], *(int(t) for t in tokens[1:])
    if magic not in (b"P5", b"P6"):
        raise SampleReadError(path, f"not a binary PGM/PPM (magic {magic!r})")
    channels = 3 if magic == b"P6" else 1
    dtype = np.dtype("u1") if maxval < 256 else np.dtype("<u2" if little_endian_16bit else ">u2")
    count = width * height * channels
    payload = data[pos + 1 : pos + 1 + count * dtype.itemsize]  # one whitespace after maxval
    if len(payload) != count * dtype.itemsize:
        raise SampleReadError(path, f"truncated: {len(payload)} of {count * dtype.itemsize} bytes")
    values = np.frombuffer(payload, dtype=dtype).astype(dtype.newbyteorder("="))
    return values.reshape((height, width, channels) if channels == 3 else (height, width))


@functools.lru_cache(maxsize=4)
def _undistort_maps(camera: str, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    K, dist = (K_RGB, DIST_RGB) if camera == "rgb" else (K_DEPTH, DIST_DEPTH)
    return cv2.initUndistortRectifyMap(K, dist, None, K, (width, height), cv2.CV_32FC1)


def undistort(image: np.ndarray, camera: str) -> np.ndarray:
    """Bilinear undistortion keeping the camera matrix (zeros outside the source)."""
    map_x, map_y = _undistort_maps(camera, image.shape[1], image.shape[0])
    return cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderValue=0)


def raw_to_depth_m(raw: np.ndarray) -> np.ndarray:
    """Kinect disparity units -> metres in [0, 10] (``depth_rel2depth_abs.m``)."""
    with np.errstate(divide="ignore"):
        depth = DEPTH_PARAM_1 / (DEPTH_PARAM_2 - raw.astype(np.float64))
    return np.clip(np.nan_to_num(depth, nan=0.0, posinf=MAX_DEPTH_M), 0.0, MAX_DEPTH_M)


@functools.lru_cache(maxsize=2)
def _rotated_rays(width: int, height: int) -> np.ndarray:
    """``R @ K_depth^-1 [u, v, 1]`` for every depth pixel, [3, H*W] float64: a depth pixel at
    z lands at ``z * ray + T`` in the RGB camera."""
    v, u = np.indices((height, width)).reshape(2, -1)
    rays = np.stack([(u - K_DEPTH[0, 2]) / K_DEPTH[0, 0], (v - K_DEPTH[1, 2]) / K_DEPTH[1, 1]])
    return R_DEPTH_TO_RGB @ np.concatenate([rays, np.ones((1, u.size))])


def register_depth_to_rgb(raw: np.ndarray) -> np.ndarray:
    """Raw Kinect frame (byte-swapped) -> depth in metres on the undistorted RGB grid."""
    height, width = raw.shape
    noise = undistort((raw >= 2047).astype(np.float32) * 255.0, "depth") > 0
    raw_u = undistort(raw.astype(np.float32), "depth").astype(np.float64)
    raw_u[(raw_u < MIN_RAW) | noise] = 2047
    z = raw_to_depth_m(raw_u).reshape(-1)
    keep = np.flatnonzero(z > 0)
    z, rays = z[keep], _rotated_rays(width, height)[:, keep]
    depth_rgb = z * rays[2] + T_DEPTH_TO_RGB[2]
    x = np.rint((z * rays[0] + T_DEPTH_TO_RGB[0]) / depth_rgb * K_RGB[0, 0] + K_RGB[0, 2])
    y = np.rint((z * rays[1] + T_DEPTH_TO_RGB[1]) / depth_rgb * K_RGB[1, 1] + K_RGB[1, 2])
    inside = (x >= 0) & (x < width) & (y >= 0) & (y < height)
    flat = y[inside].astype(np.int64) * width + x[inside].astype(np.int64)
    # The toolbox keeps the depth camera's z (not the RGB camera's) as the value.
    nearest = zbuffer_nearest(flat, z[inside].astype(np.float32), height * width)
    return nearest.reshape(height, width)


def zbuffer_nearest(flat: np.ndarray, depth: np.ndarray, size: int) -> np.ndarray:
    """Per target pixel the smallest of the positive float32 ``depth`` values landing on it
    (0 where none): one int64 sort of (pixel << 32 | depth bits), since positive floats order
    like their bit patterns; ~5x faster than ``np.minimum.at``, and exact."""
    keys = np.sort((flat.astype(np.int64) << 32) | depth.view(np.uint32).astype(np.int64))
    pixel = keys >> 32
    first = np.ones(keys.size, dtype=bool)
    first[1:] = pixel[1:] != pixel[:-1]
    out = np.zeros(size, dtype=np.float32)
    out[pixel[first]] = (keys[first] & 0xFFFFFFFF).astype(np.uint32).view(np.float32)
    return out


def synced_frames(scene: Path) -> list[tuple[str, str]]:
    """(rgb name, depth name) for every depth frame, nearest RGB in time (monotone pointer)."""
    frames: dict[str, list[tuple[float, str]]] = {"d": [], "r": []}
    for path in scene.iterdir():
        match = FRAME_RE.match(path.name)
        if match:
            frames[match.group(1)].append((float(match.group(2)), path.name))
    depths, rgbs = sorted(frames["d"]), sorted(frames["r"])
    pairs, j = [], 0
    if not rgbs:
        return pairs
    for t_depth, depth_name in depths:
        while j + 1 < len(rgbs) and abs(rgbs[j + 1][0] - t_depth) <= abs(rgbs[j][0] - t_depth):
            j += 1
        pairs.append((rgbs[j][1], depth_name))
    return pairs


@DATASETS.register("nyu_raw")
class NYURaw(DepthDataset):
    """NYUv2 raw Kinect frames registered to RGB; target = metric depth (metres)."""

    name = "nyu_raw"
    supervision = Supervision.METRIC
    target_kind = TargetKind.DEPTH
    columns = ("image", "depth")

    def read(self, row: dict[str, str]) -> RawSample:
        depth_path, image_path = self.path(row, "depth"), self.path(row, "image")
        raw = read_netpbm(depth_path, little_endian_16bit=True)
        rgb = read_netpbm(image_path)
        if raw.ndim != 2 or rgb.ndim != 3 or rgb.dtype != np.uint8:
            raise SampleReadError(depth_path, "expected a 16-bit PGM and an 8-bit PPM")
        if raw.shape != (HEIGHT, WIDTH) or rgb.shape[:2] != (HEIGHT, WIDTH):
            raise SampleReadError(
                depth_path, f"depth {raw.shape} / image {rgb.shape[:2]}: the Kinect calibration "
                f"is for {HEIGHT} x {WIDTH} frames"
            )  # fmt: skip
        depth_m = register_depth_to_rgb(raw)
        image = undistort(rgb, "rgb").astype(np.float32) / 255.0
        mask = (depth_m > 0) & (depth_m < MAX_DEPTH_M)
        return {"image": image, "target": depth_m, "mask": mask, "intrinsics": K_RGB}

    def sample_id(self, row: dict[str, str]) -> str:
        # Two depth frames may share an RGB frame: the depth frame names the sample.
        return str(Path(row["depth"]).with_suffix("")).replace("/", "__")

    @classmethod
    def scan(cls, root: Path, split: str) -> list[dict[str, str]]:
        if split not in ("train", "all"):
            raise ValueError(f"nyu_raw splits are 'train' and 'all', got {split!r}")
        root = Path(root)
        excluded = set()
        if split == "train" and (root / "exclude_scenes.txt").is_file():
            excluded = set((root / "exclude_scenes.txt").read_text().split())
        rows = []
        for scene in sorted(p for p in root.iterdir() if p.is_dir() and p.name not in excluded):
            for rgb, depth in synced_frames(scene):
                rows.append({"image": f"{scene.name}/{rgb}", "depth": f"{scene.name}/{depth}"})
        return rows
