"""HR-WSI (training, UTSS): web stereo disparity with per-image valid masks.

Layout (docs/design.md §10)::

    <root>/HRWSI/{train,val}/imgs/<id>.jpg        (or <root>/{train,val}/... when root is HRWSI)
    <root>/HRWSI/{train,val}/gts/<id>.png          disparity (larger = nearer), unknown scale/shift
    <root>/HRWSI/{train,val}/valid_masks/<id>.png  non-zero = valid

The ground truth is read unchanged and divided by its dtype's maximum (8-bit per the public
loaders, 16-bit accepted too); only the mask decides validity, since 0 is a legitimate disparity
once the shift is unknown. Counts: train 20,378, val 400.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gp2.data.adapters.redweb import find_subdir, read_gray_map
from gp2.data.base import DepthDataset, RawSample
from gp2.data.io import full_size, plan_reduction, read_image_rgb
from gp2.data.transforms import reduce_maps
from gp2.errors import SampleReadError
from gp2.registry import DATASETS
from gp2.structures import Supervision, TargetKind


@DATASETS.register("hrwsi")
class HRWSI(DepthDataset):
    """HR-WSI image + disparity + mask triples; target = disparity up to scale and shift."""

    name = "hrwsi"
    supervision = Supervision.UTSS
    target_kind = TargetKind.DISPARITY
    columns = ("image", "disparity", "valid_mask")
    expected_counts = {"train": 20378, "val": 400}

    def read(self, row: dict[str, str]) -> RawSample:
        gt_path, mask_path = self.path(row, "disparity"), self.path(row, "valid_mask")
        gt = read_gray_map(gt_path)
        valid = read_gray_map(mask_path) != 0
        image_path = self.path(row, "image")
        reduction = plan_reduction(image_path)
        image = read_image_rgb(image_path, reduction)
        for path, array in ((gt_path, gt), (mask_path, valid)):
            if array.shape != full_size(image, reduction):
                raise SampleReadError(path, f"shape {array.shape} != image {image.shape[:2]}")
        disparity = gt.astype(np.float32) / float(np.iinfo(gt.dtype).max)
        raw = {"image": image, "target": disparity, "mask": valid}
        return reduce_maps(raw, reduction, self.target_kind)

    @classmethod
    def scan(cls, root: Path, split: str) -> list[dict[str, str]]:
        root = Path(root)
        images = find_subdir(root, f"{split}/imgs", "HRWSI")
        rows = []
        for image in sorted(images.glob("*.jpg")):
            base = image.parent.parent
            gt, mask = (
                base / "gts" / f"{image.stem}.png",
                base / "valid_masks" / f"{image.stem}.png",
            )
            if gt.is_file() and mask.is_file():
                rel = {"image": image, "disparity": gt, "valid_mask": mask}
                rows.append({k: v.relative_to(root).as_posix() for k, v in rel.items()})
        return rows
