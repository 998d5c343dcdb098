"""``disparity_folder`` (training, UTSS): your own images with disparity maps of unknown scale
and shift (stereo matching, another model's relative depth turned disparity, web stereo).

Layout (the rules every folder dataset shares: ``gp2/data/adapters/_folderbase.py``)::

    <root>/dataset.yaml            kind: disparity (optionally invalid_value: N)
    <root>/images/<name>.jpg       or .jpeg / .png; <name> may hold subfolders
    <root>/disparity/<name>.png    8 or 16 bit (divided by its maximum), or .npy / .pfm / .exr
    <root>/masks/<name>.png        optional, non-zero = valid
    <root>/intrinsics.txt          optional, one K for all images (or intrinsics/<name>.txt)

Larger is nearer; any scale and any shift (so 0 and negative values are valid disparities):
only the mask, non-finite values and ``invalid_value`` mark holes.
"""

from __future__ import annotations

from gp2.data.adapters._folderbase import IMAGES, INTRINSICS, MAP_SUFFIXES, MASKS, MapFolder, Part
from gp2.registry import DATASETS
from gp2.structures import Supervision, TargetKind


@DATASETS.register("disparity_folder")
class DisparityFolder(MapFolder):
    """Images + disparity maps up to scale and shift in one folder."""

    name = "disparity_folder"
    kind = "disparity"
    supervision = Supervision.UTSS
    target_kind = TargetKind.DISPARITY
    parts = (IMAGES, Part("disparity", "disparity", MAP_SUFFIXES, "disparity map"), MASKS,
             INTRINSICS)  # fmt: skip
    columns = tuple(part.column for part in parts)
