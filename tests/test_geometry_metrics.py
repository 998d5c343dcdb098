"""The right-angle error: a geometry metric the scale-only alignment keeps (the shift cost has
tests/test_shift_cost.py)."""

import math

import numpy as np
import pytest
import torch

from gp2.data import build_dataset
from gp2.evaluation.planarity import right_angle_error

# --- scale_right_angle_err_deg -------------------------------------------------------------------

H, W, F = 48, 64, 40.0
K = np.array([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1.0]])
# A room around the camera (x right, y down, z forward): plane n.X = h with h > 0.
ROOM = [
    (np.array([-1.0, 0, 0]), 2.0),  # left wall x = -2
    (np.array([1.0, 0, 0]), 2.5),  # right wall x = 2.5
    (np.array([0, 1.0, 0]), 1.5),  # floor y = 1.5
    (np.array([0, -1.0, 0]), 1.2),  # ceiling y = -1.2
    (np.array([0, 0, 1.0]), 6.0),  # back wall z = 6
]


def _room():
    """Ray-cast the room with numpy: z-depth, plane ids and normals at every pixel."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / F, (v - K[1, 2]) / F, np.ones_like(u)], axis=-1)
    hits = np.full((len(ROOM), H, W), np.inf)
    for i, (n, h) in enumerate(ROOM):
        facing = rays @ n
        hits[i] = np.where(facing > 0, h / np.where(facing > 0, facing, 1.0), np.inf)
    plane_id = hits.argmin(axis=0)
    depth = hits.min(axis=0)  # rays have z = 1: the ray parameter is the z-depth
    normals = np.stack([ROOM[i][0] for i in range(len(ROOM))])[plane_id].transpose(2, 0, 1)
    return depth, plane_id, normals


def _angle(a, b):
    cosine = abs(a @ b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return math.degrees(math.acos(min(1.0, cosine)))


def _expected_right_angle_error(shift, plane_id):
    """Independently: adding ``c`` to the disparity of plane n.X = h gives the plane
    (n + c*h*e_z).X = h (as 1/z = n.r/h and r_z = 1), so the angles follow from the normals."""
    turned = [n + shift * h * np.array([0, 0, 1.0]) for n, h in ROOM]
    seen = [i for i in range(len(ROOM)) if (plane_id == i).sum() >= 50]
    errors = [
        abs(_angle(turned[a], turned[b]) - 90.0)
        for i, a in enumerate(seen)
        for b in seen[i + 1 :]
        if abs(_angle(ROOM[a][0], ROOM[b][0]) - 90.0) <= 1.0
    ]
    return sum(errors) / len(errors), len(errors)


def _right_angle(depth, plane_id, normals, valid=None):
    valid = np.isfinite(depth) if valid is None else valid
    return right_angle_error(
        torch.from_numpy(depth),
        torch.from_numpy(K),
        torch.from_numpy(plane_id),
        torch.from_numpy(valid),
        torch.from_numpy(normals),
    )


def test_right_angle_error_is_zero_on_the_true_room_and_any_scale_of_it():
    depth, plane_id, normals = _room()
    assert _expected_right_angle_error(0.0, plane_id) == (0.0, 8)  # 8 perpendicular pairs
    assert _right_angle(depth, plane_id, normals) == pytest.approx(0.0, abs=1e-9)
    assert _right_angle(3.7 * depth, plane_id, normals) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("shift", [0.05, 0.15])
def test_right_angle_error_measures_the_bend_of_a_disparity_shift(shift):
    depth, plane_id, normals = _room()
    bent = 1.0 / (1.0 / depth + shift)
    expected, pairs = _expected_right_angle_error(shift, plane_id)
    assert pairs == 8 and expected > 1.0  # a visible bend
    assert _right_angle(bent, plane_id, normals) == pytest.approx(expected, rel=1e-9)
    assert _right_angle(0.2 * bent, plane_id, normals) == pytest.approx(expected, rel=1e-9)


def test_right_angle_error_is_nan_without_two_perpendicular_planes():
    depth, plane_id, normals = _room()
    side_walls = np.isin(plane_id, [0, 1])  # parallel: no right angle
    assert math.isnan(_right_angle(depth, plane_id, normals, side_walls))
    assert math.isnan(_right_angle(depth, plane_id, normals, plane_id == 4))


def test_right_angle_error_is_small_on_rendered_ground_truth():
    dataset = build_dataset("synthetic", None, "test", num=2, size=(64, 64), kinds=["indoor"])
    for sample in (dataset[0], dataset[1]):
        value = right_angle_error(
            sample["target"][0],
            sample["intrinsics"],
            sample["plane_id"][0],
            sample["mask"][0],
            sample["normals"],
        )
        assert 0.0 <= value < 1e-5, sample["id"]  # measured < 1e-6
