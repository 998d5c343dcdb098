"""Stereo matching to UTSS disparity: accuracy on rendered pairs, the LR check, the keep filter."""

from __future__ import annotations

import numpy as np
import pytest

from gp2.data.stereo import bad_pixel_rate, disparity_from_stereo, keep_image
from gp2.data.synthetic import render_stereo


def _shifted_pair(shift: int, height: int = 40, width: int = 96, seed: int = 0):
    """A random texture and the same texture moved ``shift`` px left (left(u) = right(u - d))."""
    rng = np.random.default_rng(seed)
    texture = rng.integers(0, 256, size=(height, width + 40, 3)).astype(np.uint8)
    left = texture[:, 20 : 20 + width]
    right = texture[:, 20 + shift : 20 + shift + width]
    return np.ascontiguousarray(left), np.ascontiguousarray(right)


@pytest.mark.parametrize("shift,min_disparity", [(7, 0), (-5, -16)])
def test_known_constant_shift_is_recovered(shift, min_disparity):
    left, right = _shifted_pair(shift)
    disparity, valid = disparity_from_stereo(left, right, min_disparity=min_disparity)
    assert valid.mean() > 0.8
    assert np.abs(disparity[valid] - shift).max() <= 0.5


def test_bad_pixel_rate_on_rendered_pairs_is_bounded():
    rates, fractions = [], []
    for seed in range(6):
        s = render_stereo(seed, 64, 96)
        disparity, valid = disparity_from_stereo(s["image"], s["right"])
        keep = valid & s["mask"]  # the sky is matched at ~0 px but has no ground truth
        rates.append(bad_pixel_rate(disparity, keep, s["disparity"], threshold_px=2.0))
        fractions.append(valid.mean())
    # Measured here: bad-2 0.43 % of the kept pixels on average (worst image 1.0 %), 95.5 % of
    # the pixels kept.
    assert np.mean(rates) < 0.006 and max(rates) < 0.015
    assert np.mean(fractions) > 0.93


def test_lr_threshold_only_removes_pixels():
    s = render_stereo(2, 48, 80)
    d_strict, v_strict = disparity_from_stereo(s["image"], s["right"], lr_threshold_px=0.25)
    d_loose, v_loose = disparity_from_stereo(s["image"], s["right"], lr_threshold_px=3.0)
    assert not (v_strict & ~v_loose).any() and v_strict.sum() < v_loose.sum()
    assert np.array_equal(d_strict[v_strict], d_loose[v_strict])
    assert (d_loose[~v_loose] == 0).all()


def test_bad_input_is_refused():
    left, right = _shifted_pair(3)
    with pytest.raises(ValueError, match="sizes differ"):
        disparity_from_stereo(left, right[:, :-1])
    with pytest.raises(ValueError, match="multiple of 16"):
        disparity_from_stereo(left, right, num_disparities=20)
    with pytest.raises(ValueError, match="shape"):
        disparity_from_stereo(left[..., 0, None].repeat(4, axis=2), right)


def test_keep_image_filter_and_reasons():
    ramp = np.tile(np.linspace(0, 20, 50, dtype=np.float32), (10, 1))
    all_valid = np.ones_like(ramp, bool)
    assert keep_image(ramp, all_valid) == (True, "kept")
    assert keep_image(ramp, np.zeros_like(all_valid)) == (False, "no valid disparity")
    few = all_valid.copy()
    few[:, :15] = False  # 70 % valid
    assert keep_image(ramp, few)[1].startswith("too few valid pixels")
    assert keep_image(ramp * 0.3, all_valid)[1].startswith("disparity range too small")
    assert keep_image(ramp * 0.3, all_valid, min_range_px=4)[0]
