"""PCM: official normalisation and point cloud, training pairs, the focal/shift chain, fitting."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from gp2.losses.pcm import pcm_loss, pcm_loss_terms
from gp2.models import build_model, load_model, save_model
from gp2.models.pcm import (
    MIN_SHIFTED_DEPTH,
    PCM,
    PointPlaneRegressor,
    fov_focal_px,
    normalize_depth,
    pcm_training_pair,
    point_cloud,
    sample_pixels,
)

SMALL = dict(num_points=256, width=8, grid=8)


def room_depth(height: int, width: int, focal_px: float, camera_height: float, wall: float):
    """z-depth of a floor ``camera_height`` below the camera meeting a fronto-parallel wall."""
    v = torch.arange(height, dtype=torch.float32)[:, None].expand(height, width)
    below = (v - height / 2.0).clamp_min(1e-3)
    floor = camera_height * focal_px / below
    return torch.minimum(floor, torch.full_like(floor, wall))[None, None]


def test_normalize_depth_matches_the_official_numpy_formula():
    rng = np.random.default_rng(0)
    depth = rng.uniform(1.0, 9.0, (2, 1, 16, 20)).astype(np.float32)
    mask = rng.random(depth.shape) > 0.2
    out = normalize_depth(torch.from_numpy(depth), torch.from_numpy(mask)).numpy()
    for b in range(2):
        valid = depth[b][mask[b]]
        shifted = valid - valid.min() + 0.5
        np.testing.assert_allclose(out[b][mask[b]], shifted / np.percentile(shifted, 98), 1e-5)
        assert (out[b][~mask[b]] == 0).all()


def test_point_cloud_known_values():
    depth = torch.full((1, 1, 4, 6), 2.0)
    points, valid = point_cloud(depth, torch.tensor([2.0]), with_rays=True)
    assert points.shape == (1, 24, 5) and valid.all()
    # Pixel (v=0, u=0), principal point (W/2, H/2) = (3, 2): x = -3*2/2, y = -2*2/2.
    torch.testing.assert_close(points[0, 0], torch.tensor([-3.0, -2.0, 2.0, -1.5, -1.0]))
    assert point_cloud(depth, torch.tensor([2.0]), with_rays=False)[0].shape == (1, 24, 3)
    depth[0, 0, 0, 0] = 0.0
    assert point_cloud(depth, torch.tensor([2.0]), False)[1].sum() == 23
    # Picking pixels gives the same points as the full cloud at those pixels.
    index = torch.tensor([[23, 7, 0]])
    picked, valid = point_cloud(depth, torch.tensor([2.0]), True, index)
    torch.testing.assert_close(
        picked, point_cloud(depth, torch.tensor([2.0]), True)[0][:, [23, 7, 0]]
    )
    assert valid.tolist() == [[True, True, False]]
    assert (sample_pixels(valid.expand(1, 3).clone(), 5) != 2).all()


def test_fov_focal():
    assert fov_focal_px(64) == pytest.approx(32 * math.sqrt(3))
    assert fov_focal_px(100, 90.0) == pytest.approx(50.0)


def test_training_pair_shift_makes_depth_proportional_to_truth():
    torch.manual_seed(0)
    depth = torch.cat([room_depth(32, 40, 30.0, h, w) for h, w in ((1.5, 6.0), (0.5, 20.0))])
    mask = torch.ones_like(depth, dtype=torch.bool)
    mask[1, :, :4] = False
    focal = torch.tensor([30.0, 45.0])
    pair = pcm_training_pair(depth, focal, mask, generator=torch.Generator().manual_seed(1))
    n, shift = pair["depth_norm"], pair["shift"]
    for b in range(2):
        ratio = (n[b] - shift[b])[mask[b]] / depth[b][mask[b]]
        torch.testing.assert_close(ratio, ratio.mean().expand_as(ratio), rtol=1e-4, atol=0)
        # n is the official normalisation of a depth: its 98th percentile is 1.
        assert torch.quantile(n[b][mask[b]], 0.98).item() == pytest.approx(1.0, abs=1e-5)
        assert (n[b][~mask[b]] == 0).all()
    assert ((shift >= -0.25) & (shift <= 0.8)).all()
    assert ((pair["focal_scale"] >= 0.6) & (pair["focal_scale"] <= 1.25)).all()
    torch.testing.assert_close(pair["focal_px"], focal * pair["focal_scale"])


def test_untrained_pcm_is_the_identity():
    pcm = PCM(**SMALL).eval()
    n = normalize_depth(room_depth(32, 32, 30.0, 1.0, 8.0))
    out = pcm(n, torch.tensor([30.0]))
    torch.testing.assert_close(out["focal_scale"], torch.ones(1))
    torch.testing.assert_close(out["shift"], torch.zeros(1))


def test_recover_runs_focal_shift_focal_with_the_official_clamp():
    pcm = PCM(**SMALL).eval()
    with torch.no_grad():
        pcm.focal_model.head[-1].bias.fill_(math.log(2.0))  # alpha = 2 at every call
        pcm.shift_model.head[-1].bias.fill_(0.9)  # above the official 0.6 clamp
    depth = room_depth(32, 32, 30.0, 1.0, 8.0)
    depth[..., :2, :] = 0.0  # invalid rows stay invalid
    out = pcm.recover(depth)
    f0 = fov_focal_px(32)
    torch.testing.assert_close(out["focal_px"], torch.tensor([f0 / 4.0]))
    torch.testing.assert_close(out["shift"], torch.tensor([0.6]))
    n = normalize_depth(depth)
    valid = depth > 0
    expected = torch.where(valid, (n - 0.6).clamp_min(MIN_SHIFTED_DEPTH), torch.zeros_like(n))
    torch.testing.assert_close(out["depth"], expected)


def test_regressor_is_a_set_function_and_eval_sampling_is_fixed():
    torch.manual_seed(0)
    net = PointPlaneRegressor(5, width=8, grid=8).eval()
    torch.nn.init.normal_(net.head[-1].weight)
    points = torch.randn(2, 300, 5)
    with torch.no_grad():
        shuffled = points[:, torch.randperm(300)]
        torch.testing.assert_close(net(points), net(shuffled), rtol=1e-5, atol=1e-5)
    pcm = PCM(**SMALL).eval()
    torch.nn.init.normal_(pcm.shift_model.head[-1].weight)
    n = normalize_depth(room_depth(32, 32, 30.0, 1.0, 8.0))
    f = torch.tensor([30.0])
    with torch.no_grad():
        assert pcm.depth_shift(n, f).item() == pcm.depth_shift(n, f).item()


def test_normals_features_and_the_orientation_plane():
    # The true depth and focal (no normalisation, whose added shift bends the floor).
    n = room_depth(16, 16, 14.0, 1.0, 6.0)
    f = torch.tensor([14.0])
    plain, _ = point_cloud(n, f, True)
    with_normals, _ = point_cloud(n, f, True, with_normals=True)
    # The normals come last; xyz and rays are unchanged.
    assert with_normals.shape == (1, 256, 8)
    torch.testing.assert_close(with_normals[..., :5], plain)
    floor_pixel = 13 * 16 + 8  # on the floor, inside the image: normal (0, -1, 0) (facing up)
    torch.testing.assert_close(with_normals[0, floor_pixel, 5:], torch.tensor([0.0, -1.0, 0.0]))
    net = PointPlaneRegressor(8, width=8, grid=8, orientation=True)
    cells = net._plane_cells(with_normals)
    assert cells.shape == (1, 4, 256)
    no_normal = with_normals[0, :, 5:].abs().sum(-1) == 0
    assert no_normal.any() and torch.all(cells[0, 3, no_normal] == 64)
    assert torch.all(cells[0, 3, ~no_normal] < 64)
    # A point without a normal is on no orientation cell: moving its xyz-free features there
    # changes nothing on that plane.
    features = torch.randn(1, 4, 256)
    splat = net._splat(features, cells[:, 3])
    moved = features.clone()
    moved[..., no_normal] += 5.0
    torch.testing.assert_close(net._splat(moved, cells[:, 3]), splat)
    with pytest.raises(ValueError, match="normal channels"):
        PointPlaneRegressor(5, orientation=True)
    pcm = PCM(**SMALL, normals=True).eval()
    torch.nn.init.normal_(pcm.focal_model.head[-1].weight)
    with torch.no_grad():
        assert pcm.focal_scale(n, f).shape == (1,)


def test_pcm_loss_terms_in_both_focal_spaces():
    prediction = {"focal_scale": torch.tensor([0.5, 2.0]), "shift": torch.tensor([0.1, -0.2])}
    target = {"focal_scale": torch.tensor([1.0, 1.0]), "shift": torch.tensor([0.0, 0.0])}
    linear = pcm_loss_terms(prediction, target)
    torch.testing.assert_close(linear["focal_scale"], torch.tensor([0.5, 1.0]))
    torch.testing.assert_close(linear["shift"], torch.tensor([0.1, 0.2]))
    torch.testing.assert_close(pcm_loss(prediction, target), torch.tensor([0.6, 1.2]))
    # In log space halving and doubling alpha cost the same: the same relative focal error.
    log = pcm_loss_terms(prediction, target, "log")
    torch.testing.assert_close(log["focal_scale"], torch.full((2,), math.log(2.0)))
    torch.testing.assert_close(log["shift"], linear["shift"])
    with pytest.raises(ValueError, match="focal_space"):
        pcm_loss(prediction, target, "sqrt")


def test_empty_cloud_is_a_clear_error():
    with pytest.raises(ValueError, match="no valid point"):
        sample_pixels(torch.zeros(1, 10, dtype=torch.bool), 4)


def test_pcm_fits_known_focal_and_shift():
    torch.manual_seed(0)
    scenes = [(1.0 + 0.2 * i, 5.0 + i) for i in range(8)]
    depth = torch.cat([room_depth(32, 32, 28.0, h, w) for h, w in scenes])
    pair = pcm_training_pair(
        depth, torch.full((8,), 28.0), generator=torch.Generator().manual_seed(0)
    )
    pcm = PCM(**SMALL).train()
    optimiser = torch.optim.Adam(pcm.parameters(), lr=3e-3)
    losses = []
    for _ in range(60):
        loss = pcm_loss(pcm(pair["depth_norm"], pair["focal_px"]), pair).mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        losses.append(loss.item())
    print(f"\nPCM fit: L1 {losses[0]:.3f} -> {np.mean(losses[-5:]):.3f}")
    assert np.mean(losses[-5:]) < 0.5 * losses[0], losses


def test_leres_pcm_preset_contract_and_round_trip(tmp_path):
    torch.manual_seed(0)
    model = build_model("leres_pcm", depth_model="tiny_lrn", **SMALL)
    assert model.output_space == "log_depth"
    assert model.config == {"name": "leres_pcm", "depth_model": "tiny_lrn", **SMALL}
    image = torch.rand(2, 3, 64, 96)
    log_depth = model(image)
    assert log_depth.shape == (2, 1, 64, 96) and torch.isfinite(log_depth).all()
    log_depth.mean().backward()
    assert all(torch.isfinite(p.grad).all() for p in model.depth_model.parameters())
    model.eval()
    out = model.infer(image)
    assert set(out) == {"depth", "log_depth", "focal_px", "shift"}
    assert out["focal_px"].shape == out["shift"].shape == (2,)
    loaded = load_model(save_model(tmp_path / "pcm.pt", model))
    with torch.no_grad():
        torch.testing.assert_close(loaded(image), model(image), rtol=0, atol=0)
    with pytest.raises(ValueError, match="multiple of 32"):
        model(torch.rand(1, 3, 48, 64))


def test_training_pair_from_synthetic_scenes_with_known_intrinsics():
    from gp2.data import build_dataset
    from gp2.data.collate import collate

    dataset = build_dataset(
        "synthetic", root=None, split="train", num=4, size=(32, 48), seed=0, supervision="metric"
    )
    batch = collate([dataset[i] for i in range(4)])
    depth, mask = batch["target"], batch["mask"]
    pair = pcm_training_pair(depth, batch["intrinsics"][:, 0, 0], mask)
    for b in range(4):
        ratio = (pair["depth_norm"][b] - pair["shift"][b])[mask[b]] / depth[b][mask[b]]
        torch.testing.assert_close(ratio, ratio.mean().expand_as(ratio), rtol=1e-4, atol=0)
    out = PCM(**SMALL).train()(pair["depth_norm"], pair["focal_px"])
    assert torch.isfinite(pcm_loss(out, pair)).all()
