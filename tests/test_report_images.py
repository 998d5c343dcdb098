"""The trainer's image log: image | target | prediction rows drawn by gp2.evaluation.report."""

from __future__ import annotations

import numpy as np

from gp2.evaluation.report import depth_triptych_rows


def _ramp(height: int = 8, width: int = 12) -> np.ndarray:
    return np.tile(np.linspace(1.0, 6.0, width, dtype=np.float32), (height, 1))


def test_rows_hold_the_image_and_both_depths_side_by_side():
    rng = np.random.default_rng(0)
    images = rng.random((2, 8, 12, 3), dtype=np.float32)
    depth = _ramp()
    mask = np.ones_like(depth, bool)
    mask[:, :3] = False
    grid = depth_triptych_rows(images, [depth * mask] * 2, [mask] * 2, [depth] * 2)
    assert grid.shape == (16, 36, 3) and grid.dtype == np.uint8
    assert np.array_equal(grid[:8, :12], (images[0] * 255).astype(np.uint8))
    assert not grid[:, 12:15].any()  # invalid target pixels are black
    prediction = grid[:8, 24:].astype(int).sum(axis=-1)
    assert (np.diff(prediction[0]) <= 0).all() and prediction[0, 0] > prediction[
        0, -1
    ]  # near=bright


def test_each_panel_is_normalised_on_its_own_so_unknown_scale_does_not_show():
    depth = _ramp()
    mask = np.ones_like(depth, bool)
    image = np.zeros((8, 12, 3), np.float32)
    one = depth_triptych_rows([image], [depth], [mask], [depth])
    scaled = depth_triptych_rows([image], [7.0 * depth], [mask], [0.01 * depth])
    assert np.array_equal(one, scaled)
