import math

import pytest
import torch

from gp2 import geometry


def _batch(seed=0, b=3, h=7, w=9):
    g = torch.Generator().manual_seed(seed)
    depth = torch.rand(b, 1, h, w, generator=g) * 5 + 0.5
    mask = torch.rand(b, 1, h, w, generator=g) > 0.3
    return depth, mask


def test_masked_median_matches_per_image_torch_median():
    x, mask = _batch()
    got = geometry.masked_median(x, mask)
    for i in range(x.shape[0]):
        assert got[i] == torch.median(x[i][mask[i]])


def test_masked_statistics_ignore_nan_at_invalid_pixels():
    x, mask = _batch(1)
    dirty = torch.where(mask, x, torch.tensor(float("nan")))
    for fn in (geometry.masked_mean, geometry.masked_std, geometry.masked_median):
        assert torch.equal(fn(dirty, mask), fn(x, mask))


def test_conversions_round_trip():
    depth, mask = _batch(2)
    log_depth = geometry.depth_to_log_depth(depth, mask)
    back = geometry.log_depth_to_depth(log_depth)
    assert torch.allclose(back[mask], depth[mask])
    disp = geometry.log_depth_to_disparity(log_depth)
    assert torch.allclose(disp[mask], geometry.depth_to_disparity(depth)[mask])
    assert torch.all(geometry.depth_to_disparity(depth, mask)[~mask] == 0)


def test_unproject_known_point():
    depth = torch.full((1, 1, 4, 6), 2.0)
    k = torch.tensor([[[10.0, 0, 2.5], [0, 20.0, 1.5], [0, 0, 1]]])
    pts = geometry.unproject(depth, k)
    assert pts.shape == (1, 4, 6, 3)
    # pixel u=5, v=0: x=(5-2.5)*2/10, y=(0-1.5)*2/20
    assert torch.allclose(pts[0, 0, 5], torch.tensor([0.5, -0.15, 2.0]))
    assert geometry.unproject(depth[0, 0], k[0]).shape == (4, 6, 3)


def test_alignment_recovers_known_scale_and_shift():
    depth, mask = _batch(3)
    log_pred = torch.log(depth) - math.log(3.0)
    shift = geometry.align_log_median(log_pred, depth, mask)
    assert torch.allclose(shift, torch.full_like(shift, math.log(3.0)), atol=1e-5)
    scale = geometry.align_scale_lstsq(depth / 4.0, depth, mask)
    assert torch.allclose(scale, torch.full_like(scale, 4.0))
    disp = 1.0 / depth
    a, b = geometry.align_scale_shift_lstsq((disp - 0.3) / 2.0, disp, mask)
    assert torch.allclose(a, torch.full_like(a, 2.0), atol=1e-4)
    assert torch.allclose(b, torch.full_like(b, 0.3), atol=1e-4)
    aligned = geometry.align_disparity_to_depth((disp - 0.3) / 2.0, depth, mask, depth_cap=10.0)
    assert torch.allclose(aligned[mask], depth[mask], rtol=1e-4)


def test_bad_shapes_raise_value_error():
    depth, mask = _batch()
    with pytest.raises(ValueError, match="mask"):
        geometry.check_map_and_mask(depth, mask.float())
    with pytest.raises(ValueError, match="x"):
        geometry.check_map_and_mask(depth[:, 0], mask)
