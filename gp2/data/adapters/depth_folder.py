"""``depth_folder`` (training, metric or UTS): your own images with their depth maps.

Layout (the rules every folder dataset shares: ``gp2/data/adapters/_folderbase.py``)::

    <root>/dataset.yaml          kind: depth, supervision: metric | uts, unit: mm (m, cm, 1/N m)
    <root>/images/<name>.jpg     or .jpeg / .png; <name> may hold subfolders
    <root>/depth/<name>.png      a 16-bit PNG in the declared unit, or .npy / .pfm / .exr
    <root>/masks/<name>.png      optional, non-zero = valid
    <root>/intrinsics.txt        optional, one K for all images (or intrinsics/<name>.txt)

Depth is z along the optical axis, served in metres (stored value / values per metre of the
unit); 0, negative and non-finite values are holes, and so is ``invalid_value``. A ``uts`` folder
is known up to one scale per image (its unit changes nothing but that scale).
"""

from __future__ import annotations

from gp2.data.adapters._folderbase import IMAGES, INTRINSICS, MAP_SUFFIXES, MASKS, MapFolder, Part
from gp2.registry import DATASETS
from gp2.structures import Supervision, TargetKind


@DATASETS.register("depth_folder")
class DepthFolder(MapFolder):
    """Images + depth maps in one folder; the supervision is the folder's ``dataset.yaml``'s."""

    name = "depth_folder"
    kind = "depth"
    supervision = Supervision.METRIC  # replaced by dataset.yaml's for each folder
    target_kind = TargetKind.DEPTH
    parts = (IMAGES, Part("depth", "depth", MAP_SUFFIXES, "depth map"), MASKS, INTRINSICS)
    columns = tuple(part.column for part in parts)
