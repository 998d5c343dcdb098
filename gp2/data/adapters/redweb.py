"""ReDWeb V1 (training, UTSS): 8-bit relative-depth maps, 255 = sky / invalid.

Layout (docs/design.md §10)::

    <root>/ReDWeb_V1/Imgs/<name>.jpg        (or <root>/Imgs/ when root is ReDWeb_V1 itself)
    <root>/ReDWeb_V1/RDs/<name>.png         8-bit grey, same stem

The map is a negative disparity: 0 is nearest, larger is farther, 255 is masked (MiDaS
maintainers on the MiDaS tracker). The target is ``1 - v/255``: an affine map of ``-v``, so a
disparity up to the scale and shift the UTSS loss ignores, larger = nearer. No official split:
every pair belongs to ``train``.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from gp2.data.base import DepthDataset, RawSample
from gp2.data.io import full_size, plan_reduction, read_image_rgb
from gp2.data.transforms import reduce_maps
from gp2.errors import SampleReadError
from gp2.registry import DATASETS
from gp2.structures import Supervision, TargetKind

INVALID_VALUE = 255
MAP_DTYPES = (np.uint8, np.uint16)


def read_gray_map(path: str | Path, dtypes: tuple[type, ...] = MAP_DTYPES) -> np.ndarray:
    """A single-channel PNG read without conversion, its dtype checked against ``dtypes``.

    ``cv2.IMREAD_GRAYSCALE`` would silently turn a 16-bit map into 8 bits (and a colour map
    into luminance), so the file is read unchanged and anything unexpected is an error.
    """
    path = Path(path)
    if not path.is_file():
        raise SampleReadError(path, "file does not exist")
    data = np.fromfile(str(path), dtype=np.uint8)
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if image is None:
        raise SampleReadError(path, "cannot be decoded as an image (corrupt or truncated?)")
    if image.ndim != 2:
        raise SampleReadError(path, f"expected a single-channel map, got shape {image.shape}")
    if image.dtype not in dtypes:
        names = ", ".join(np.dtype(d).name for d in dtypes)
        raise SampleReadError(path, f"expected dtype {names}, got {image.dtype}")
    return image


def find_subdir(root: Path, relative: str, wrapper: str) -> Path:
    """``root/relative`` or ``root/wrapper/relative``: accept the archive folder or its parent."""
    for base in (root, root / wrapper):
        if (base / relative).is_dir():
            return base / relative
    raise FileNotFoundError(f"neither {root / relative} nor {root / wrapper / relative} exists")


@DATASETS.register("redweb")
class ReDWeb(DepthDataset):
    """ReDWeb V1 image + relative-depth pairs; target = disparity up to scale and shift."""

    name = "redweb"
    supervision = Supervision.UTSS
    target_kind = TargetKind.DISPARITY
    columns = ("image", "rd")

    def read(self, row: dict[str, str]) -> RawSample:
        rd = read_gray_map(self.path(row, "rd"), (np.uint8,))
        image_path = self.path(row, "image")
        reduction = plan_reduction(image_path)
        image = read_image_rgb(image_path, reduction)
        if full_size(image, reduction) != rd.shape:
            raise SampleReadError(self.path(row, "rd"), f"map {rd.shape} != image {image.shape}")
        disparity = 1.0 - rd.astype(np.float32) / 255.0
        raw = {"image": image, "target": disparity, "mask": rd != INVALID_VALUE}
        return reduce_maps(raw, reduction, self.target_kind)

    @classmethod
    def scan(cls, root: Path, split: str) -> list[dict[str, str]]:
        if split != "train":
            raise ValueError(f"ReDWeb has no official split; use 'train', got {split!r}")
        root = Path(root)
        images = find_subdir(root, "Imgs", "ReDWeb_V1")
        rows = []
        for image in sorted(images.glob("*.jpg")):
            rd = image.parent.parent / "RDs" / f"{image.stem}.png"
            if rd.is_file():
                rows.append(
                    {
                        "image": image.relative_to(root).as_posix(),
                        "rd": rd.relative_to(root).as_posix(),
                    }
                )
        return rows
