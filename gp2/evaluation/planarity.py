"""Plane-wise geometry of a prediction: do true planes stay planes, with the right orientation?

For every plane of the ground truth (``plane_id`` >= 0, from the synthetic renderer) the predicted
depth is unprojected with the true intrinsics and a plane is fitted to those points by least
squares (the smallest principal axis). Two errors follow:

- planarity: the RMS distance of the points to that plane divided by their mean depth.
- orientation: the angle in degrees between the fitted normal and the true normal.

Planarity alone cannot see an unknown disparity shift: a plane ``n.X = c`` has a disparity affine
in the pixel coordinates, ``1/z = (n.r(u, v))/c``, and adding a constant keeps it affine, so a
shifted plane is still a plane, only turned. The orientation error is what sees the shift.

The right-angle error measures the same bending where the truth knows the angle: room walls,
floor and ceiling meet at 90°, and a shift turns each plane by its own amount, so the fitted
angle between two of them moves away from 90°.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import torch
from torch import Tensor

from gp2.geometry import unproject

RIGHT_ANGLE_TOLERANCE_DEG = 1.0  # a pair of true planes counts as perpendicular within this


@dataclass(frozen=True)
class PlaneFit:
    """A least-squares plane through the unprojected pixels of one true plane (float64).

    ``normal``: the fitted unit normal ``[3]`` (sign arbitrary); ``rms``: the RMS distance of
    the points to it; ``mean_depth``: their mean z; ``true_normal``: the mean of the served
    normals over the plane's pixels ``[3]`` (not normalised), None without normals.
    """

    plane_id: int
    normal: Tensor
    rms: Tensor
    mean_depth: Tensor
    true_normal: Tensor | None


def fit_planes(
    depth: Tensor,
    intrinsics: Tensor,
    plane_id: Tensor,
    valid: Tensor,
    normals: Tensor | None = None,
    min_pixels: int = 50,
) -> list[PlaneFit]:
    """One :class:`PlaneFit` per true plane with >= ``min_pixels`` valid pixels.

    Args:
        depth: predicted z-depth ``[H,W]`` (any scale).
        intrinsics: ``[3,3]`` in pixels of ``depth``.
        plane_id: int ``[H,W]``, ``-1`` where no plane.
        valid: bool ``[H,W]``.
        normals: true unit normals ``[3,H,W]`` (camera frame), or None.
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
        true_normal = None if normals is None else normals[:, members].double().mean(dim=1)
        fits.append(
            PlaneFit(pid, vh[-1], singular[-1] / len(p) ** 0.5, p[:, 2].mean(), true_normal)
        )
    return fits


def plane_angle_deg(normal_a: Tensor, normal_b: Tensor) -> float:
    """The angle between two planes given by their normals (any length or sign), in [0°, 90°]."""
    cosine = torch.abs(normal_a @ normal_b) / (normal_a.norm() * normal_b.norm()).clamp(min=1e-12)
    return math.degrees(math.acos(min(1.0, float(cosine))))


def plane_fits(
    depth: Tensor,
    intrinsics: Tensor,
    plane_id: Tensor,
    valid: Tensor,
    normals: Tensor | None = None,
    min_pixels: int = 50,
) -> list[dict[str, float]]:
    """One ``{"plane_id", "planarity", "normal_err_deg"}`` per plane with >= ``min_pixels`` pixels
    (arguments as :func:`fit_planes`; both errors are scale-free). Without normals no angle is
    given."""
    out = []
    for fit in fit_planes(depth, intrinsics, plane_id, valid, normals, min_pixels):
        entry = {"plane_id": fit.plane_id, "planarity": float(fit.rms / fit.mean_depth)}
        if fit.true_normal is not None:
            cosine = torch.abs(fit.normal @ fit.true_normal) / fit.true_normal.norm().clamp(
                min=1e-12
            )
            entry["normal_err_deg"] = math.degrees(math.acos(min(1.0, float(cosine))))
        out.append(entry)
    return out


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


def right_angle_error(
    depth: Tensor,
    intrinsics: Tensor,
    plane_id: Tensor,
    valid: Tensor,
    normals: Tensor,
    min_pixels: int = 50,
    tolerance_deg: float = RIGHT_ANGLE_TOLERANCE_DEG,
) -> float:
    """Mean ``|fitted angle - true angle|`` in degrees over the pairs of true planes that are
    perpendicular (true angle within ``tolerance_deg`` of 90°), planes fitted as
    :func:`fit_planes` does; NaN when no such pair has enough pixels. Scale-free; arguments as
    :func:`fit_planes` (``normals`` required: they give the true angles)."""
    fits = fit_planes(depth, intrinsics, plane_id, valid, normals, min_pixels)
    errors = []
    for a, b in itertools.combinations(fits, 2):
        true_angle = plane_angle_deg(a.true_normal, b.true_normal)
        if abs(true_angle - 90.0) <= tolerance_deg:
            errors.append(abs(plane_angle_deg(a.normal, b.normal) - true_angle))
    return sum(errors) / len(errors) if errors else math.nan
