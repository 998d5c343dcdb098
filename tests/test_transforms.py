"""Augmentations keep geometry (planes stay planar under the updated intrinsics), never turn an
invalid pixel valid, leave targets alone under colour jitter; collate builds the batch contract."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gp2.data.collate import collate
from gp2.data.transforms import (
    ColorJitter,
    Compose,
    Crop,
    HFlip,
    Pad,
    RandomScaleCrop,
    Resize,
    build_train_transform,
    crop_sample,
    hflip_sample,
    pad_sample,
    resize_sample,
)
from gp2.geometry import unproject

NORMAL = np.array([0.4, -0.25, 1.0])  # plane n.X = OFFSET, tilted about both axes
OFFSET = 2.0


def intrinsics(fx=60.0, fy=55.0, u0=60.3, v0=45.7) -> torch.Tensor:
    return torch.tensor([[fx, 0, u0], [0, fy, v0], [0, 0, 1]], dtype=torch.float32)


def plane_sample(height=96, width=128, seed=0, invalid_share=0.0) -> dict:
    """A camera looking at the plane NORMAL.X = OFFSET: exact z-depth through the intrinsics,
    a linear-ramp image (channel 0 = column, channel 1 = row, in source pixels / 1000), the
    source column/row of every pixel as extra maps, and optionally random invalid pixels."""
    k = intrinsics().double()
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    rays = np.stack([(u - k[0, 2].item()) / k[0, 0].item(), (v - k[1, 2].item()) / k[1, 1].item()])
    depth = OFFSET / (NORMAL[0] * rays[0] + NORMAL[1] * rays[1] + NORMAL[2])
    assert depth.min() > 0
    rng = np.random.default_rng(seed)
    mask = rng.random((height, width)) >= invalid_share
    image = np.stack([u / 1000, v / 1000, rng.random((height, width))]).astype(np.float32)
    return {
        "image": torch.from_numpy(image),
        "target": torch.from_numpy(depth.astype(np.float32))[None],
        "mask": torch.from_numpy(mask)[None],
        "intrinsics": intrinsics(),
        "normals": torch.from_numpy(
            np.broadcast_to((NORMAL / np.linalg.norm(NORMAL))[:, None, None], (3, height, width))
            .astype(np.float32)
            .copy()
        ),
        "plane_id": torch.from_numpy(rng.integers(0, 5, (1, height, width))),
        "source_u": torch.from_numpy(u.astype(np.float32))[None],
        "source_v": torch.from_numpy(v.astype(np.float32))[None],
        "supervision": "metric",
        "target_kind": "depth",
        "dataset": "plane",
        "id": f"plane_{seed}",
    }


def plane_residual(sample: dict, k: torch.Tensor | None = None, mirrored: bool = False) -> float:
    """Largest |n.X / OFFSET - 1| (≈ relative depth error) over valid pixels, X unprojected with
    the sample's intrinsics, n the known plane normal (x negated once the image is mirrored).
    The plane is known, not fitted: a wrong principal point or focal length shears the points
    linearly, which keeps a plane planar but moves it."""
    k = sample["intrinsics"] if k is None else k
    points = unproject(sample["target"][None].double(), k[None].double())[0]
    points = points[sample["mask"][0]].numpy()
    normal = NORMAL * [-1.0, 1.0, 1.0] if mirrored else NORMAL
    return float(np.abs(points @ normal / OFFSET - 1.0).max())


def is_mirrored(sample: dict) -> bool:
    """Whether the source columns run right to left in the output (valid pixels only)."""
    valid = sample["mask"][0].numpy()
    columns = np.broadcast_to(np.arange(valid.shape[1]), valid.shape)[valid]
    return bool(np.corrcoef(columns, sample["source_u"][0].numpy()[valid])[0, 1] < 0)


def test_intrinsics_follow_each_step_with_the_pixel_centre_convention():
    sample = plane_sample(height=40, width=50)
    fx, fy, u0, v0 = 60.0, 55.0, 60.3, 45.7
    k = resize_sample(sample, (80, 75))["intrinsics"]  # sx = 1.5, sy = 2
    expected = [[fx * 1.5, 0, (u0 + 0.5) * 1.5 - 0.5], [0, fy * 2, (v0 + 0.5) * 2 - 0.5], [0, 0, 1]]
    torch.testing.assert_close(k, torch.tensor(expected, dtype=torch.float32))
    k = crop_sample(sample, 3, 7, 20, 30)["intrinsics"]
    torch.testing.assert_close(k[:2, 2], torch.tensor([u0 - 7, v0 - 3]))
    k = pad_sample(sample, 2, 5, 0, 1)["intrinsics"]
    torch.testing.assert_close(k[:2, 2], torch.tensor([u0 + 5, v0 + 2]))
    k = hflip_sample(sample)["intrinsics"]
    torch.testing.assert_close(k, intrinsics(u0=49 - u0))


def pipeline(fused: bool, target_interp: str, scale: tuple[float, float], crop, flip) -> Compose:
    """Resize -> Pad -> Crop -> HFlip step by step, or with the fused RandomScaleCrop."""
    if fused:
        return Compose([RandomScaleCrop(crop, scale, None, target_interp), HFlip(flip)])
    pad = (int(crop[0] * 1.2), int(crop[1] * 1.2))
    return Compose([Resize(None, scale, target_interp), Pad(pad), Crop(crop), HFlip(flip)])


@pytest.mark.parametrize("fused", [False, True])
@pytest.mark.parametrize("seed", range(6))
def test_mask_aware_linear_keeps_a_tilted_plane_planar(seed, fused):
    transform = pipeline(fused, "linear", (0.6, 1.7), (100, 120), 0.5)
    source = plane_sample(seed=seed, invalid_share=0.05)
    assert plane_residual(source) < 1e-5
    out = transform(source, np.random.default_rng(seed))
    assert out["mask"].sum() > 0.25 * out["mask"].numel()
    assert plane_residual(out, mirrored=is_mirrored(out)) < 2e-5
    assert plane_residual(out, mirrored=not is_mirrored(out)) > 1e-2


def test_the_plane_check_catches_a_half_pixel_error():
    out = resize_sample(plane_sample(), (131, 175), target_interp="linear")
    sx, sy = 175 / 128, 131 / 96
    naive = out["intrinsics"].clone()  # u0' = u0 s, the corner convention
    naive[0, 2], naive[1, 2] = 60.3 * sx, 45.7 * sy
    assert plane_residual(out) < 2e-5
    assert plane_residual(out, naive) > 2e-4


@pytest.mark.parametrize("fused", [False, True])
@pytest.mark.parametrize("flip", [0.0, 1.0])
@pytest.mark.parametrize("seed", range(4))
def test_nearest_copies_the_source_pixel_the_updated_intrinsics_point_at(flip, seed, fused):
    transform = pipeline(fused, "nearest", (0.55, 1.8), (90, 130), flip)
    source = plane_sample(seed=seed, invalid_share=0.2)
    out = transform(source, np.random.default_rng(seed))
    (fx, _, u0), (_, fy, v0) = source["intrinsics"].double()[:2].tolist()
    (fx_out, _, u0_out), (_, fy_out, v0_out) = out["intrinsics"].double()[:2].tolist()
    v_out, u_out = np.mgrid[0:90, 0:130].astype(np.float64)
    sign = -1.0 if flip else 1.0  # a flip mirrors the scene: x -> -x
    u = u0 + sign * fx * (u_out - u0_out) / fx_out  # the source pixel on the same ray
    v = v0 + fy * (v_out - v0_out) / fy_out
    inside = (u > -0.5) & (u < 127.5) & (v > -0.5) & (v < 95.5)
    no_tie = (np.abs(u % 1 - 0.5) > 1e-3) & (np.abs(v % 1 - 0.5) > 1e-3)
    check = inside & no_tie
    assert check.mean() > 0.3
    col, row = np.rint(u[check]).astype(int), np.rint(v[check]).astype(int)
    np.testing.assert_array_equal(out["source_u"][0].numpy()[check], col)
    np.testing.assert_array_equal(out["source_v"][0].numpy()[check], row)
    np.testing.assert_array_equal(out["target"][0].numpy()[check], source["target"][0, row, col])
    np.testing.assert_array_equal(out["mask"][0].numpy()[check], source["mask"][0, row, col])
    assert not out["mask"][0].numpy()[~inside].any()  # padding is invalid
    assert set(out["plane_id"].unique().tolist()) <= {-1, 0, 1, 2, 3, 4}
    # The image is interpolated at the same back-mapped point (channels 0/1 are ramps of 1e-3
    # per source pixel). Shrinking uses INTER_AREA, which treats pixels as constants: up to
    # ~1/8 px off on a ramp; a half-pixel error would be 5e-4.
    interior = (u > 2) & (u < 125) & (v > 2) & (v < 93)
    np.testing.assert_allclose(out["image"][0].numpy()[interior], u[interior] / 1000, atol=1.5e-4)
    np.testing.assert_allclose(out["image"][1].numpy()[interior], v[interior] / 1000, atol=1.5e-4)


def test_flip_negates_the_normals_x_and_they_match_the_unprojected_plane():
    out = hflip_sample(resize_sample(plane_sample(), (120, 160), target_interp="linear"))
    assert plane_residual(out, mirrored=True) < 2e-5
    expected = NORMAL * [-1, 1, 1] / np.linalg.norm(NORMAL)
    np.testing.assert_allclose(out["normals"][:, 5, 7].numpy(), expected, atol=1e-6)
    assert torch.equal(out["normals"], out["normals"][:, :1, :1].expand_as(out["normals"]))


def random_mask_sample(rng: np.random.Generator, height: int, width: int) -> dict:
    """Blobs and salt of invalid pixels holding NaN, inf or huge values; valid depth in [1, 2]."""
    blobs = torch.nn.functional.interpolate(
        torch.rand(1, 1, height // 8 + 1, width // 8 + 1), size=(height, width), mode="nearest"
    )[0, 0].numpy()
    mask = (blobs > 0.3) & (rng.random((height, width)) > 0.05)
    target = rng.uniform(1.0, 2.0, (height, width)).astype(np.float32)
    junk = rng.choice(np.array([np.nan, np.inf, 1e9, 0.0, -5.0], np.float32), (height, width))
    target = np.where(mask, target, junk)
    sample = plane_sample(height, width, seed=int(rng.integers(1 << 30)))
    sample["target"] = torch.from_numpy(target)[None]
    sample["mask"] = torch.from_numpy(mask)[None]
    return sample


@pytest.mark.parametrize("target_interp", ["nearest", "linear"])
def test_no_invalid_pixel_becomes_valid(target_interp):
    rng = np.random.default_rng(0)
    torch.manual_seed(0)
    transform = Compose(
        [Resize(scale=(0.4, 2.5), target_interp=target_interp), Pad((48, 48)), Crop((48, 48))]
    )
    transform = Compose([*transform.transforms, HFlip(0.5), ColorJitter(0.3)])
    for _ in range(60):
        source = random_mask_sample(rng, int(rng.integers(30, 90)), int(rng.integers(30, 90)))
        out = transform(source, rng)
        valid = out["mask"][0].numpy()
        values = out["target"][0].numpy()[valid]
        assert np.isfinite(values).all() and values.min() >= 1.0 and values.max() <= 2.0
        # The nearest source pixel of every valid output pixel was valid.
        col = out["source_u"][0].numpy()[valid].astype(int)
        row = out["source_v"][0].numpy()[valid].astype(int)
        assert source["mask"][0].numpy()[row, col].all()


def test_linear_target_needs_its_whole_support_valid():
    source = plane_sample(height=20, width=20)
    source["mask"][0, 10, 10] = False  # one hole
    out = resize_sample(source, (47, 47), target_interp="linear")
    x = (np.arange(47) + 0.5) * 20 / 47 - 0.5  # source coordinate of each output pixel
    touches = np.abs(x - 10) < 1 - 1e-3  # bilinear support includes column/row 10
    outside = (x < 0) | (x > 19)  # beyond the outer pixel centres: would be extrapolated
    expected_invalid = (touches[:, None] & touches[None, :]) | outside[:, None] | outside[None, :]
    assert outside.sum() == 2 and expected_invalid.sum() > 4
    np.testing.assert_array_equal(~out["mask"][0].numpy(), expected_invalid)


def test_color_jitter_is_brightness_then_contrast_then_saturation():
    image = torch.rand(3, 9, 11) * 0.5 + 0.2  # no clamping needed
    b, c, s = np.random.default_rng(4).uniform(0.7, 1.3, size=3)

    def grey(x):
        return 0.299 * x[0] + 0.587 * x[1] + 0.114 * x[2]

    x = image * b
    x = (x - grey(x).mean()) * c + grey(x).mean()
    x = (x - grey(x)) * s + grey(x)
    out = ColorJitter(0.3)({"image": image}, np.random.default_rng(4))["image"]
    torch.testing.assert_close(out, x.clamp(0, 1))


def test_color_jitter_changes_only_the_image():
    source = plane_sample(seed=3, invalid_share=0.3)
    out = ColorJitter(0.4)(source, np.random.default_rng(1))
    for key in ("target", "mask", "intrinsics", "normals", "plane_id"):
        assert torch.equal(out[key], source[key]), key
    assert not torch.equal(out["image"], source["image"])
    assert out["image"].min() >= 0 and out["image"].max() <= 1


def test_train_transform_is_reproducible_and_fixed_size():
    transform = build_train_transform(crop_size=(64, 80), scale_jitter=(1.0, 1.2))
    source = plane_sample(height=50, width=200, seed=1, invalid_share=0.1)
    a = transform(source, np.random.default_rng(7))
    b = transform(source, np.random.default_rng(7))
    c = transform(source, np.random.default_rng(8))
    for key in ("image", "target", "mask", "intrinsics"):
        assert torch.equal(a[key], b[key])
    assert not torch.equal(a["image"], c["image"])
    assert a["image"].shape == (3, 64, 80) and a["target"].shape == a["mask"].shape == (1, 64, 80)
    assert a["image"].dtype == torch.float32 and a["mask"].dtype == torch.bool
    assert torch.equal(source["target"], plane_sample(50, 200, 1, 0.1)["target"])  # input intact


def test_transform_rejects_samples_off_the_contract():
    bad = plane_sample()
    bad["mask"] = bad["mask"].float()
    with pytest.raises(ValueError, match="plane_0.*bool"):
        build_train_transform(crop_size=32)(bad, np.random.default_rng(0))
    with pytest.raises(ValueError, match="Pad"):
        Crop((200, 200))(plane_sample(), np.random.default_rng(0))
    flat = {**plane_sample(), "depth_2d": torch.zeros(96, 128)}
    with pytest.raises(ValueError, match=r"depth_2d is \[H,W\]"):
        HFlip(1.0)(flat, np.random.default_rng(0))


def batch_sample(i: int, size=(8, 8), supervision="uts", k=True) -> dict:
    sample = {
        "image": torch.full((3, *size), float(i)),
        "target": torch.full((1, *size), i + 1.0),
        "mask": torch.ones((1, *size), dtype=torch.bool),
        "supervision": supervision,
        "target_kind": "disparity" if supervision == "utss" else "depth",
        "dataset": f"d{i % 2}",
        "id": f"s{i}",
        "num_skipped": i,
    }
    if k:
        sample["intrinsics"] = intrinsics()
    return sample


def test_collate_builds_the_batch_contract():
    supervisions = ["metric", "uts", "utss"]
    batch = collate([batch_sample(i, supervision=s) for i, s in enumerate(supervisions)])
    assert batch["image"].shape == (3, 3, 8, 8) and batch["mask"].dtype == torch.bool
    assert batch["target"][:, 0, 0, 0].tolist() == [1.0, 2.0, 3.0]
    assert batch["is_uts"].tolist() == [True, True, False] and batch["is_uts"].dtype == torch.bool
    assert batch["supervision"] == supervisions and batch["id"] == ["s0", "s1", "s2"]
    assert batch["target_kind"] == ["depth", "depth", "disparity"]
    assert batch["dataset"] == ["d0", "d1", "d0"] and batch["num_skipped"] == 3
    assert batch["num_skipped_per_sample"] == [0, 1, 2]
    assert batch["intrinsics"].shape == (3, 3, 3)
    assert "intrinsics" not in collate([batch_sample(0), batch_sample(1, k=False)])


def test_collate_names_the_sample_of_another_size():
    with pytest.raises(ValueError, match="'s1'.*image"):
        collate([batch_sample(0), batch_sample(1, size=(8, 9))])


def rendered_sample(seed: int, kind: str) -> dict:
    """A synthetic scene (exact z-depth, plane ids, normals) in the sample contract."""
    from gp2.data.synthetic import render_scene

    scene = render_scene(seed=seed, height=96, width=128, kind=kind)
    mask = scene["mask"]
    return {
        "image": torch.from_numpy(scene["image"].transpose(2, 0, 1).copy()),
        "target": torch.from_numpy(np.where(mask, scene["depth"], 0).astype(np.float32))[None],
        "mask": torch.from_numpy(mask)[None],
        "intrinsics": torch.from_numpy(scene["intrinsics"].astype(np.float32)),
        "normals": torch.from_numpy(scene["normals"].transpose(2, 0, 1).copy()),
        "plane_id": torch.from_numpy(scene["plane_id"])[None],
        "supervision": "metric",
        "target_kind": "depth",
        "dataset": "synthetic",
        "id": f"{kind}_{seed}",
    }


def interior(region: np.ndarray, margin: int) -> np.ndarray:
    """Pixels of ``region`` whose (2 margin + 1)² neighbourhood lies inside it."""
    padded = np.pad(region, margin, constant_values=False)
    out = np.ones_like(region)
    size = 2 * margin + 1
    for dy in range(size):
        for dx in range(size):
            out &= padded[dy : dy + region.shape[0], dx : dx + region.shape[1]]
    return out


def fitted_planes(sample: dict, margin: int) -> dict[int, tuple[np.ndarray, float]]:
    """Per plane id (>= 30 pixels away from its edges): the plane a.X = 1 fitted to the points
    unprojected with the sample's intrinsics, and the largest |a.X - 1|."""
    points = unproject(sample["target"][None].double(), sample["intrinsics"][None].double())[0]
    plane_id, mask = sample["plane_id"][0].numpy(), sample["mask"][0].numpy()
    planes = {}
    for pid in np.unique(plane_id[plane_id >= 0]).tolist():
        region = interior((plane_id == pid) & mask, margin)
        if region.sum() >= 30:
            xyz = points[torch.from_numpy(region)].numpy()
            a, *_ = np.linalg.lstsq(xyz, np.ones(len(xyz)), rcond=None)
            planes[pid] = a, float(np.abs(xyz @ a - 1).max())
    return planes


@pytest.mark.parametrize("flip", [0.0, 1.0])
@pytest.mark.parametrize("kind", ["indoor", "outdoor"])
def test_rendered_planes_stay_planar_after_the_train_transform(kind, flip):
    """Each plane of a rendered scene is, after the transform and unprojected with the updated
    intrinsics, still planar and the same 3D plane (mirrored in x by a flip), and the carried
    normals are its normal."""
    transform = build_train_transform(crop_size=(64, 80), hflip=flip, target_interp="linear")
    rng = np.random.default_rng(0)
    num_planes = 0
    for seed in range(3):
        source = rendered_sample(seed, kind)
        before = fitted_planes(source, margin=0)
        out = transform(source, rng)
        # Away from plane edges: the zoom is <= 1.2, so the bilinear support spans < 2 px.
        for pid, (a, residual) in fitted_planes(out, margin=2).items():
            assert residual < 1e-5, (seed, pid)
            expected = before[pid][0] * ([-1.0, 1.0, 1.0] if flip else 1.0)
            assert np.linalg.norm(a - expected) < 1e-5 * np.linalg.norm(a), (seed, pid)
            region = torch.from_numpy(out["plane_id"][0].numpy() == pid) & out["mask"][0]
            normal = out["normals"][:, region].mean(dim=1).double().numpy()
            cosine = abs(normal @ a) / np.linalg.norm(normal) / np.linalg.norm(a)
            assert cosine > 0.999, (seed, pid)
            num_planes += 1
    assert num_planes >= 3


def test_default_transform_copies_whole_source_pixels_of_a_rendered_scene():
    """Nearest resampling: every valid output pixel carries the depth, plane id and normal of one
    source pixel together (nothing blended across planes or into the sky)."""
    source = rendered_sample(1, "outdoor")
    out = build_train_transform(crop_size=(64, 80))(source, np.random.default_rng(2))

    def pixels(sample, mask):
        values = [sample["target"], sample["plane_id"].float(), sample["normals"]]
        return {tuple(p) for p in torch.cat(values)[:, mask].T.tolist()}

    valid = out["mask"][0]
    assert valid.float().mean() > 0.05
    assert pixels(out, valid) <= pixels(source, source["mask"][0])
    assert (out["plane_id"][0][~valid] == -1).all()


# --- reduced decoding (gp2.data.io.plan_reduction + reduce_maps) -------------------------------


def rendered_files(tmp_path, seed: int, kind: str, size=(192, 256)):
    """A rendered scene as an adapter meets it: the image as a JPEG file, the maps in memory
    at full resolution (target 0 where invalid)."""
    from gp2.data.io import write_image_rgb
    from gp2.data.synthetic import render_scene

    scene = render_scene(seed=seed, height=size[0], width=size[1], kind=kind)
    path = tmp_path / f"{kind}_{seed}.jpg"
    write_image_rgb(path, scene["image"])
    raw = {
        "target": np.where(scene["mask"], scene["depth"], 0).astype(np.float32),
        "mask": scene["mask"],
        "intrinsics": scene["intrinsics"],
        "plane_id": scene["plane_id"],
    }
    return path, raw


def as_sample(raw: dict) -> dict:
    """An adapter's numpy read as the sample contract (what to_sample makes of it)."""
    return {
        "image": torch.from_numpy(np.ascontiguousarray(raw["image"].transpose(2, 0, 1))),
        "target": torch.from_numpy(np.ascontiguousarray(raw["target"]))[None],
        "mask": torch.from_numpy(np.ascontiguousarray(raw["mask"]))[None],
        "intrinsics": torch.as_tensor(np.asarray(raw["intrinsics"]), dtype=torch.float32),
        "plane_id": torch.from_numpy(np.ascontiguousarray(raw["plane_id"]))[None],
        "supervision": "metric",
        "target_kind": "depth",
        "dataset": "rendered",
        "id": "rendered",
    }


@pytest.mark.parametrize("target_interp", ["nearest", "linear"])
@pytest.mark.parametrize("factor", [2, 4])
def test_a_reduced_read_is_the_full_sample_resized_to_its_grid(tmp_path, factor, target_interp):
    """Maps and intrinsics of a reduced read equal resize_sample of the full-resolution sample to
    the reduced grid (after dropping the partial last block: 190 x 254 is no multiple of 4)."""
    from gp2.data.io import Reduction, read_image_rgb
    from gp2.data.transforms import reduce_maps

    path, raw = rendered_files(tmp_path, 0, "indoor", size=(190, 254))
    reduction = Reduction(factor, (190, 254), target_interp)
    reduced = reduce_maps({**raw, "image": read_image_rgb(path, reduction)}, reduction, "depth")
    height, width = reduction.size
    full = crop_sample(as_sample({**raw, "image": read_image_rgb(path)}), 0, 0,
                       height * factor, width * factor)  # fmt: skip
    expected = resize_sample(full, (height, width), target_interp)
    got = as_sample(reduced)
    assert got["image"].shape == (3, height, width)
    for key in ("target", "mask", "plane_id"):
        torch.testing.assert_close(got[key], expected[key], rtol=1e-6, atol=0)
    torch.testing.assert_close(got["intrinsics"], expected["intrinsics"])


@pytest.mark.parametrize("kind", ["indoor", "outdoor"])
def test_rendered_planes_stay_planar_through_a_reduced_read_and_the_train_transform(tmp_path, kind):
    """The invariant of test_rendered_planes_stay_planar_after_the_train_transform, with the
    image decoded at 1/2: each plane, unprojected with the reduced (then transformed)
    intrinsics, is still planar and the same 3D plane."""
    from gp2.data.io import plan_reduction, read_image_rgb
    from gp2.data.transforms import reduce_maps

    # Shorter side 192 -> 72 x up to 1.2 = 86.4 px kept, <= 96: decoded at 1/2.
    transform = build_train_transform(
        crop_size=(64, 80), resize_shorter=72, hflip=0.0, target_interp="linear"
    )
    rng = np.random.default_rng(0)
    num_planes = 0
    for seed in range(2):
        path, raw = rendered_files(tmp_path, seed, kind)
        reduction = plan_reduction(path, transform.decode_hint)
        assert reduction is not None and reduction.factor == 2
        reduced = as_sample(reduce_maps({**raw, "image": read_image_rgb(path, reduction)},
                                        reduction, "depth"))  # fmt: skip
        before = fitted_planes(as_sample({**raw, "image": read_image_rgb(path)}), margin=0)
        for sample, margin in ((reduced, 1), (transform(reduced, rng), 2)):
            for pid, (a, residual) in fitted_planes(sample, margin).items():
                assert residual < 1e-5, (seed, pid)
                assert np.linalg.norm(a - before[pid][0]) < 1e-5 * np.linalg.norm(a), (seed, pid)
                num_planes += 1
    assert num_planes >= 6


def test_a_reduced_nearest_read_copies_whole_source_pixels(tmp_path):
    """Default (nearest) targets: every valid pixel after a reduced read and the transform is
    one valid source pixel's depth and plane id together; nothing invalid is blended in."""
    from gp2.data.io import plan_reduction, read_image_rgb
    from gp2.data.transforms import reduce_maps

    transform = build_train_transform(crop_size=(64, 80), resize_shorter=72)
    path, raw = rendered_files(tmp_path, 1, "outdoor")
    reduction = plan_reduction(path, transform.decode_hint)
    reduced = as_sample(reduce_maps({**raw, "image": read_image_rgb(path, reduction)},
                                    reduction, "depth"))  # fmt: skip
    out = transform(reduced, np.random.default_rng(2))

    def pixels(target, plane_id, mask):
        return set(zip(target[mask].tolist(), plane_id[mask].tolist()))

    valid = out["mask"][0]
    assert valid.float().mean() > 0.05
    source = pixels(raw["target"], raw["plane_id"], raw["mask"])
    assert pixels(out["target"][0], out["plane_id"][0], valid) <= source


def test_reduced_decoding_only_where_the_resize_shrinks_enough(tmp_path):
    """A factor r only when the transform keeps no more than min(H, W) // r pixels on the
    shorter side (at its largest zoom, 1.2); never for PNG, nor without the option or a hint."""
    from gp2.data.io import decode_hint, plan_reduction, write_image_rgb

    image = np.random.default_rng(0).random((192, 256, 3)).astype(np.float32)
    jpeg, png = tmp_path / "a.jpg", tmp_path / "a.png"
    write_image_rgb(jpeg, image)
    write_image_rgb(png, image)

    def factor(path, **options):
        hint = build_train_transform(crop_size=(16, 16), **options).decode_hint
        reduction = plan_reduction(path, hint)
        return 1 if reduction is None else reduction.factor

    assert factor(jpeg) == 1  # no shorter-side resize: zoom >= 1
    assert factor(jpeg, resize_shorter=80) == 2  # keeps 96 = 192 // 2
    assert factor(jpeg, resize_shorter=81) == 1  # keeps 97.2 > 96
    assert factor(jpeg, resize_shorter=40) == 4
    assert factor(jpeg, resize_shorter=20) == 4  # 1/8 would fit, but is not among the factors
    assert factor(jpeg, resize_shorter=20, scale_jitter=(1.0, 2.25)) == 4  # keeps 45 <= 48
    assert factor(jpeg, resize_shorter=20, reduced_decode=False) == 1
    assert factor(png, resize_shorter=20) == 1
    hint = build_train_transform(crop_size=(16, 16), resize_shorter=20).decode_hint
    assert plan_reduction(jpeg) is None  # no hint open
    with decode_hint(hint):
        assert plan_reduction(jpeg).factor == 4
    assert plan_reduction(jpeg) is None


@pytest.mark.parametrize("factor", [2, 4, 8])
@pytest.mark.parametrize("kind", ["indoor", "outdoor"])
def test_reduced_decode_is_within_a_level_of_full_decode_and_area(tmp_path, factor, kind):
    """Against full decoding + INTER_AREA on the same grid: measured 0.48-0.67 8-bit levels mean
    |diff| on these scenes (benchmark_data.py measures the benchmark's images); and on that grid,
    not one a source pixel away."""
    import cv2

    from gp2.data.io import Reduction, read_image_rgb

    path, _ = rendered_files(tmp_path, 0 if kind == "indoor" else 1, kind)
    reduction = Reduction(factor, (192, 256))
    height, width = reduction.size
    reduced = read_image_rgb(path, reduction) * 255.0
    full = read_image_rgb(path) * 255.0

    def area(image):
        return cv2.resize(
            np.ascontiguousarray(image), (width, height), interpolation=cv2.INTER_AREA
        )

    mad = np.abs(reduced - area(full)).mean()
    assert mad < 0.8
    shifted = np.pad(full, ((1, 0), (1, 0), (0, 0)), mode="edge")[:-1, :-1]
    assert np.abs(reduced - area(shifted)).mean() > 1.5 * mad


def _with_exif_orientation(jpeg: bytes, orientation: int) -> bytes:
    """``jpeg`` with an APP1 Exif segment whose IFD0 holds one Orientation tag."""
    tiff = b"II*\x00" + (8).to_bytes(4, "little") + (1).to_bytes(2, "little")
    tiff += (0x0112).to_bytes(2, "little") + (3).to_bytes(2, "little") + (1).to_bytes(4, "little")
    tiff += orientation.to_bytes(2, "little") + b"\x00\x00" + (0).to_bytes(4, "little")
    payload = b"Exif\x00\x00" + tiff
    return jpeg[:2] + b"\xff\xe1" + (len(payload) + 2).to_bytes(2, "big") + payload + jpeg[2:]


def test_jpeg_size_and_reduced_reads_ignore_exif_orientation(tmp_path):
    """The frame header is found past an Exif segment, and a reduced read keeps the pixels as
    stored (like the full read) although the Exif says "rotate 90°"."""
    import cv2

    from gp2.data.io import Reduction, jpeg_size, read_image_rgb

    rgb = np.random.default_rng(0).integers(0, 255, (30, 52, 3), dtype=np.uint8)
    ok, encoded = cv2.imencode(".jpg", rgb)
    path = tmp_path / "rotated.jpg"
    path.write_bytes(_with_exif_orientation(encoded.tobytes(), 6))
    assert cv2.imread(str(path)).shape == (52, 30, 3)  # cv2's default read would rotate it
    assert jpeg_size(path) == (30, 52)
    assert read_image_rgb(path).shape == (30, 52, 3)
    assert read_image_rgb(path, Reduction(2, (30, 52))).shape == (15, 26, 3)
    png = tmp_path / "a.png"
    cv2.imwrite(str(png), rgb)
    truncated = tmp_path / "truncated.jpg"
    truncated.write_bytes(encoded.tobytes()[:20])
    assert jpeg_size(png) is None and jpeg_size(truncated) is None
    assert jpeg_size(tmp_path / "missing.jpg") is None


def test_read_image_rgb_matches_the_plain_conversion(tmp_path):
    """The one-pass reader gives exactly uint8 / 255 in RGB order, for colour, alpha and grey."""
    import cv2

    from gp2.data.io import read_image_rgb

    bgra = np.random.default_rng(0).integers(0, 256, (9, 11, 4), dtype=np.uint8)
    for name, stored in (("c.png", bgra[..., :3]), ("a.png", bgra), ("g.png", bgra[..., 0])):
        cv2.imwrite(str(tmp_path / name), stored)
        rgb = stored[..., 2::-1] if stored.ndim == 3 else np.repeat(stored[..., None], 3, 2)
        np.testing.assert_array_equal(read_image_rgb(tmp_path / name), rgb / np.float32(255))


@pytest.mark.parametrize("name", ["megadepth", "redweb", "hrwsi", "holopix50k"])
def test_adapters_read_at_the_hinted_reduction_with_their_maps_on_its_grid(tmp_path, name):
    """Under a hint allowing 1/2 (the training mixture opens the transform's), an adapter serves
    the image at half size and its target and mask as the nearest pick of the full ones."""
    from gp2.data import build_dataset
    from gp2.data.io import DecodeHint, decode_hint
    from gp2.data.mixture import MixtureDataset
    from tests.fixtures import train_datasets as fx

    size = {"height": 48, "width": 96} if name == "holopix50k" else {"height": 40, "width": 64}
    if name == "holopix50k":
        truth = fx.write_holopix50k(tmp_path / name, num=1, **size)
        fx.make_manifest(name, truth["root"], "train")  # runs the stereo matcher once
    else:
        truth = fx.write_train_fixture(name, tmp_path / name, num=1, **size)
    dataset = build_dataset(name, truth["root"], "train")
    full = dataset.get(0, np.random.default_rng(0))
    with decode_hint(DecodeHint(shorter_side=None, max_zoom=0.5)):
        half = dataset.get(0, np.random.default_rng(0))
    assert half["image"].shape[-2:] == (size["height"] // 2, size["width"] // 2)
    torch.testing.assert_close(half["target"], full["target"][:, 1::2, 1::2])
    torch.testing.assert_close(half["mask"], full["mask"][:, 1::2, 1::2])
    # The mixture opens the transform's hint around the read (zoom <= 0.5 here: 1/2).
    transform = build_train_transform(crop_size=(8, 8), scale_jitter=(0.4, 0.5))
    mixture = MixtureDataset([dataset], transform)
    assert transform.decode_hint == DecodeHint(None, 0.5)
    assert mixture[(0, 0, 0)]["image"].shape == (3, 8, 8)
