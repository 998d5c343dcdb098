"""Plane-wise geometry of a prediction: do true planes stay planes, with the right orientation?

For every plane of the ground truth (``plane_id`` >= 0, from the synthetic renderer) the predicted
depth is unprojected with the true intrinsics and a plane is fitted to those points by least
squares (the smallest principal axis). Two errors follow:

- planarity: the RMS distance of the points to that plane divided by their mean depth.
- orientation: the angle in degrees between the fitted normal and the true normal.

Planarity alone cannot see an unknown disparity shift: a plane ``n.X = c`` has a disparity affine
in the pixel coordinates, ``1/z = (n.r(u, v))/c``, and adding a constant keeps it affine, so a
shifted plane is still a plane, only turned. The orientation error is what sees the shift.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from gp2.geometry import unproject


def plane_fits(
    depth: Tensor,
    intrinsics: Tensor,
    plane_id: Tensor,
    valid: Tensor,
    normals: Tensor | None = None,
    min_pixels: int = 50,
) -> list[dict[str, float]]:
    """One ``{"plane_id", "planarity", "normal_err_deg"}`` per plane with >= ``min_pixels`` pixels.

    Args:
        depth: predicted z-depth ``[H,W]`` (any scale: both errors are scale-free).
        intrinsics: ``[3,3]`` in pixels of ``depth``.
        plane_id: int ``[H,W]``, ``-1`` where no plane.
        valid: bool ``[H,W]``.
        normals: true unit normals ``[3,H,W]`` (camera frame); without them no angle is given.
    """
    points = unproject(torch.where(valid, depth, 0.0).double(), intrinsics.double())
    fits = []
    for pid in torch.unique(plane_id[valid]).tolist():
        members = valid & (plane_id == pid)
        if pid < 0 or int(members.sum()) < min_pixels:
            continue
        p = points[members]
        centred = p - p.mean(dim=0)
        _, singular, vh = torch.linalg.svd(centred, full_matrices=False)
        # The smallest singular value / sqrt(n) is the RMS distance to the best-fit plane.
        fit = {"plane_id": pid, "planarity": float(singular[-1] / len(p) ** 0.5 / p[:, 2].mean())}
        if normals is not None:
            true_normal = normals[:, members].double().mean(dim=1)
            cosine = torch.abs(vh[-1] @ true_normal) / true_normal.norm().clamp(min=1e-12)
            fit["normal_err_deg"] = math.degrees(math.acos(min(1.0, float(cosine))))
        fits.append(fit)
    return fits


def planarity_error(
    depth: Tensor,
    intrinsics: Tensor,
    plane_id: Tensor,
    valid: Tensor,
    normals: Tensor | None = None,
    min_pixels: int = 50,
) -> dict[str, float | None]:
    """Means over the planes of one image: ``planarity`` and ``normal_err_deg`` (None if the
    image has no plane, or no normals were given)."""
    fits = plane_fits(depth, intrinsics, plane_id, valid, normals, min_pixels)

    def mean(key: str) -> float | None:
        values = [f[key] for f in fits if key in f]
        return sum(values) / len(values) if values else None

    return {"planarity": mean("planarity"), "normal_err_deg": mean("normal_err_deg")}
