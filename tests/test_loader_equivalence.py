"""The loader's fast paths give the samples and batches of the straightforward operations they
replace, bit for bit: the target masking of ``to_sample``, the nearest resize of bool masks,
the image's area shrink on interleaved channels, collating into shared memory (README "Data
loading speed per dataset shape")."""

from __future__ import annotations

import types

import cv2
import numpy as np
import pytest
import torch

from gp2.data.base import to_sample, zero_invalid
from gp2.data.collate import collate
from gp2.data.transforms import _resize_image, _resize_nearest, build_train_transform


def awkward_values(shape: tuple[int, int], seed: int = 0) -> np.ndarray:
    """float32 values with every special case masking must handle: NaN, +-inf, -0.0,
    negatives, subnormals, huge values, and ordinary depths."""
    rng = np.random.default_rng(seed)
    values = rng.uniform(0.1, 80.0, shape).astype(np.float32)
    specials = np.array(
        [np.nan, np.inf, -np.inf, -0.0, 0.0, -3.5, 1e-45, -1e-45, 3e38, -3e38], np.float32
    )
    where = rng.random(shape) < 0.3
    values[where] = rng.choice(specials, int(where.sum()))
    return values


def test_zero_invalid_is_numpy_where_bit_for_bit():
    values = awkward_values((37, 53))
    mask = np.random.default_rng(1).random(values.shape) < 0.6
    reference = np.where(mask, values, 0.0).astype(np.float32)
    assert zero_invalid(values, mask).tobytes() == reference.tobytes()
    # A strided view (what a reduced read's nearest maps are) and the input left untouched.
    before = values.copy()
    view, view_mask = values[1::2, ::3], mask[1::2, ::3]
    reference = np.where(view_mask, view, 0.0).astype(np.float32)
    assert zero_invalid(view, view_mask).tobytes() == reference.tobytes()
    assert values.tobytes() == before.tobytes()
    with pytest.raises(ValueError, match="float32"):
        zero_invalid(values.astype(np.float64), mask)


@pytest.mark.parametrize("target_kind", ["depth", "disparity"])
def test_to_sample_masks_as_the_plain_formula(target_kind):
    """Invalid = given mask off, non-finite, or (depth) not positive; invalid targets are +0.0."""
    target = awkward_values((24, 32), seed=2)
    given = np.random.default_rng(3).random(target.shape) < 0.8
    raw = {"image": np.zeros((24, 32, 3), np.float32), "target": target, "mask": given}
    sample = to_sample(raw, target_kind, "metric" if target_kind == "depth" else "utss", "d", "x")
    valid = given & np.isfinite(target)
    if target_kind == "depth":
        valid &= target > 0
    expected = np.where(valid, target, 0.0).astype(np.float32)
    assert np.array_equal(sample["mask"][0].numpy(), valid)
    assert sample["target"][0].numpy().tobytes() == expected.tobytes()
    assert not np.signbit(sample["target"][0].numpy()[~valid]).any()  # +0.0, never -0.0


@pytest.mark.parametrize("size", [(40, 40), (23, 61), (7, 5)])
def test_nearest_resize_of_a_mask_is_the_uint8_resize_as_bools(size):
    mask = torch.from_numpy(np.random.default_rng(4).random((1, 31, 45)) < 0.5)
    out = _resize_nearest(mask, size)
    plane = cv2.resize(
        mask[0].numpy().astype(np.uint8), size[::-1], interpolation=cv2.INTER_NEAREST_EXACT
    )
    assert out.dtype == torch.bool and torch.equal(out[0], torch.from_numpy(plane != 0))
    assert out.view(torch.uint8).max() <= 1  # real bools: no byte other than 0 and 1


@pytest.mark.parametrize(
    ("window", "size"),
    [
        ((96, 128), (48, 64)),
        ((96, 128), (48, 50)),
        ((90, 120), (37, 41)),
        ((61, 73), (60, 72)),
        ((97, 131), (38, 38)),
        ((50, 70), (1, 1)),
    ],
)
def test_image_shrink_on_interleaved_channels_is_the_per_plane_area_resize(window, size):
    """Integer (per plane) and fractional ratios (interleaved), one of each, a 1-pixel output,
    from a crop (strided view) of a larger image, as RandomScaleCrop hands it over."""
    image = torch.from_numpy(np.random.default_rng(5).random((3, 100, 140), dtype=np.float32))
    crop = image[:, 3 : 3 + window[0], 7 : 7 + window[1]]
    reference = np.stack([
        cv2.resize(np.ascontiguousarray(plane), size[::-1], interpolation=cv2.INTER_AREA)
        for plane in crop.numpy()
    ])  # fmt: skip
    out = _resize_image(crop, size)
    assert out.shape == (3, *size) and out.is_contiguous()
    assert out.numpy().tobytes() == reference.tobytes()


def transformed_batch(shared: bool | None) -> dict:
    """Four 60x80 samples with holes through the training transform (crop 32x32), collated."""
    transform = build_train_transform((32, 32), resize_shorter=40)
    samples = []
    for i in range(4):
        rng = np.random.default_rng(i)
        raw = {
            "image": rng.random((60, 80, 3), dtype=np.float32),
            "target": awkward_values((60, 80), seed=i),
            "intrinsics": np.array([[50.0, 0, 40.0], [0, 50.0, 30.0], [0, 0, 1]]),
        }
        sample = to_sample(raw, "depth", "metric", "fixture", f"s{i}")
        samples.append(transform(sample, rng))
    return collate(samples, shared=shared)


def test_collate_into_shared_memory_gives_the_same_batch():
    private, shared = transformed_batch(False), transformed_batch(True)
    for key in ("image", "target", "mask", "intrinsics"):
        assert not private[key].is_shared() and shared[key].is_shared()
        assert shared[key].dtype == private[key].dtype and shared[key].shape == private[key].shape
        assert shared[key].numpy().tobytes() == private[key].numpy().tobytes(), key
    assert shared["id"] == private["id"] and torch.equal(shared["is_uts"], private["is_uts"])


def test_collate_shares_memory_in_a_loader_worker_only(monkeypatch):
    assert not transformed_batch(None)["image"].is_shared()
    worker = types.SimpleNamespace(id=0, num_workers=1)
    monkeypatch.setattr(torch.utils.data, "get_worker_info", lambda: worker)
    assert transformed_batch(None)["image"].is_shared()
