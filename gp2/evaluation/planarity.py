"""Planarity of predicted geometry: do the points of a true plane stay on a plane?

For every plane of the ground truth (``plane_id`` >= 0, from the synthetic renderer) the predicted
depth is unprojected with the true intrinsics, a plane is fitted to those points by least squares
(the smallest principal axis), and the RMS distance of the points to it is divided by their mean
depth. A geometry-preserving prediction gives ~0 up to noise; a disparity-shifted one bends planes.
"""

from __future__ import annotations

import torch
from torch import Tensor

from gp2.geometry import unproject


def plane_errors(
    depth: Tensor, intrinsics: Tensor, plane_id: Tensor, valid: Tensor, min_pixels: int = 50
) -> list[float]:
    """Relative RMS plane-fit residual of each plane with at least ``min_pixels`` valid pixels.

    Args:
        depth: predicted z-depth ``[H,W]`` (any scale: the error is relative to depth).
        intrinsics: ``[3,3]`` in pixels of ``depth``.
        plane_id: int ``[H,W]``, ``-1`` where no plane.
        valid: bool ``[H,W]``.
    """
    points = unproject(torch.where(valid, depth, 0.0).double(), intrinsics.double())
    errors = []
    for pid in torch.unique(plane_id[valid]).tolist():
        if pid < 0:
            continue
        members = valid & (plane_id == pid)
        if int(members.sum()) < min_pixels:
            continue
        p = points[members]
        centred = p - p.mean(dim=0)
        # The smallest singular value / sqrt(n) is the RMS distance to the best-fit plane.
        smallest = torch.linalg.svdvals(centred)[-1]
        errors.append(float(smallest / (len(p) ** 0.5) / p[:, 2].mean()))
    return errors


def planarity_error(
    depth: Tensor, intrinsics: Tensor, plane_id: Tensor, valid: Tensor, min_pixels: int = 50
) -> float | None:
    """Mean of :func:`plane_errors` over the planes of one image; ``None`` if it has none."""
    errors = plane_errors(depth, intrinsics, plane_id, valid, min_pixels)
    return sum(errors) / len(errors) if errors else None
