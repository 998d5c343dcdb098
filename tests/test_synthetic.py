"""Procedural scenes: exact geometry, determinism, stereo, the adapter and its disk layout."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from gp2.data import build_dataset
from gp2.data.adapters import synthetic as synthetic_adapter
from gp2.data.adapters.synthetic import SyntheticDataset
from gp2.data.synthetic import (
    FAR_M,
    NEAR_M,
    make_synthetic,
    render_scene,
    render_stereo,
    scene_config,
)
from gp2.geometry import unproject

SEEDS = [(0, "indoor"), (1, "outdoor"), (2, "indoor"), (3, "outdoor"), (4, "any"), (5, "any")]


def _points(scene: dict) -> np.ndarray:
    depth = torch.from_numpy(np.where(scene["mask"], scene["depth"], 1.0).astype(np.float64))
    return unproject(depth, torch.from_numpy(scene["intrinsics"])).numpy()


@pytest.mark.parametrize("seed,kind", SEEDS)
def test_contract_and_depth_range(seed, kind):
    s = render_scene(seed, 48, 64, kind)
    assert s["image"].shape == (48, 64, 3) and s["image"].dtype == np.float32
    assert s["image"].min() >= 0.0 and s["image"].max() <= 1.0
    assert s["depth"].dtype == np.float32 and s["plane_id"].dtype == np.int64
    valid = s["mask"]
    assert valid.any()
    assert np.array_equal(valid, np.isfinite(s["depth"]))  # sky is the only invalid region
    assert s["depth"][valid].min() > NEAR_M and s["depth"][valid].max() < FAR_M
    norms = np.linalg.norm(s["normals"][valid], axis=-1)
    np.testing.assert_allclose(norms, 1.0, atol=1e-5)
    assert (s["plane_id"][~valid] == -1).all()
    rays = _points(s)[valid]
    assert (np.sum(s["normals"][valid] * rays, axis=-1) <= 1e-6).all()  # normals face the camera
    k = s["intrinsics"]
    assert k[0, 0] == k[1, 1] and 40 <= np.degrees(2 * np.arctan(32 / k[0, 0])) <= 100


@pytest.mark.parametrize("seed,kind", SEEDS)
def test_planes_are_coplanar_and_match_normals(seed, kind):
    s = render_scene(seed, 48, 64, kind)
    points, checked = _points(s), 0
    for pid in np.unique(s["plane_id"][s["plane_id"] >= 0]):
        sel = (s["plane_id"] == pid) & s["mask"]
        if sel.sum() < 10:
            continue
        p = points[sel]
        centred = p - p.mean(axis=0)
        _, sing, vt = np.linalg.svd(centred, full_matrices=False)
        normal = vt[2]
        extent = np.linalg.norm(p, axis=1).mean()
        residual = np.abs(centred @ normal).max() / extent
        if sing[1] / extent < 1e-3:  # a sliver of pixels on a line: no plane to fit
            continue
        assert residual < 1e-4, (pid, residual)
        cosine = np.abs(s["normals"][sel] @ normal)
        assert cosine.min() > 1 - 1e-4, (pid, cosine.min())
        checked += 1
    assert checked >= 1


def test_room_floor_lies_at_world_height_zero():
    # Pins the intrinsics convention (pixel centres, principal point) and the pose together.
    s = render_scene(7, 40, 56, "indoor")
    floor = (s["plane_id"] == 4) & s["mask"]  # room faces come first; face 4 is the floor
    assert floor.sum() > 20
    cam = _points(s)[floor]
    pose = s["camera_to_world"]
    world = cam @ pose[:3, :3].T + pose[:3, 3]
    assert np.abs(world[:, 2]).max() < 1e-4 * np.linalg.norm(cam, axis=1).max()


@pytest.mark.parametrize("kind", ["indoor", "outdoor"])
def test_same_seed_same_arrays_other_seed_differs(kind):
    a, b = render_scene(11, 32, 40, kind), render_scene(11, 32, 40, kind)
    for key in ("image", "depth", "mask", "normals", "plane_id", "intrinsics"):
        assert np.array_equal(a[key], b[key]), key
    c = render_scene(12, 32, 40, kind)
    assert not np.array_equal(a["image"], c["image"])


def test_outdoor_has_invalid_sky_and_any_mixes_kinds():
    s = render_scene(1, 48, 64, "outdoor")
    assert (~s["mask"]).any() and np.isinf(s["depth"][~s["mask"]]).all()
    kinds = {render_scene(seed, 8, 8, "any")["kind"] for seed in range(12)}
    assert kinds == {"indoor", "outdoor"}


@pytest.mark.parametrize("seed,kind", [(0, "indoor"), (1, "outdoor")])
def test_stereo_disparity_is_exact_and_consistent_with_right_view(seed, kind):
    s = render_stereo(seed, 48, 64, baseline=0.2, kind=kind)
    valid, f = s["mask"], s["intrinsics"][0, 0]
    np.testing.assert_allclose(s["disparity"][valid], f * 0.2 / s["depth"][valid], rtol=1e-6)
    assert (s["disparity"][~valid] == 0).all()
    # A rectified pair sees the same z at left u and right u - d (away from occlusions).
    v, u = np.nonzero(valid)
    x = u - s["disparity"][v, u]
    inside = (x >= 0) & (x <= 62)
    v, u, x = v[inside], u[inside], x[inside]
    x0 = np.floor(x).astype(int)
    w = x - x0
    right = s["right_depth"].astype(np.float64)
    z_right = (1 - w) * right[v, x0] + w * right[v, x0 + 1]
    agree = np.abs(z_right - s["depth"][v, u]) < 1e-3 * s["depth"][v, u]
    assert agree.mean() > 0.85
    assert not np.array_equal(s["image"], s["right"])


def test_auto_baseline_gives_a_usable_disparity_range():
    s = render_stereo(3, 64, 96)
    d = s["disparity"][s["mask"]]
    assert s["baseline"] > 0 and 3.0 < np.percentile(d, 95) < 0.2 * 96


def test_scene_knobs_change_diversity_and_are_checked():
    def planes(**kw):
        return np.mean(
            [render_scene(s, 32, 32, "indoor", **kw)["plane_id"].max() for s in range(6)]
        )

    assert planes(preset="hard") > planes(num_objects=(0, 0))
    plain = render_scene(0, 32, 32, "indoor", textures=("plain",), plain_fraction=0.0)
    assert np.array_equal(plain["depth"], render_scene(0, 32, 32, "indoor")["depth"])
    with pytest.raises(TypeError, match="num_objectz"):
        scene_config(num_objectz=3)
    with pytest.raises(ValueError, match="textures"):
        scene_config(textures=("velvet",))
    with pytest.raises(ValueError, match="kind"):
        render_scene(0, 8, 8, "underwater")


# --- the synthetic adapter -------------------------------------------------------------------

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def _make_synthetic():
    return make_synthetic


def test_the_script_writes_what_the_library_writes(tmp_path):
    command = [sys.executable, str(SCRIPTS / "make_synthetic.py"), "--out", str(tmp_path / "cli"),
               "--num", "2", "--size", "16", "24", "--seed", "3", "--kinds", "indoor"]  # fmt: skip
    subprocess.run(command, check=True, capture_output=True, timeout=120)
    make_synthetic(tmp_path / "lib", 2, (16, 24), 3, ("indoor",))
    written = sorted(p.relative_to(tmp_path / "lib") for p in (tmp_path / "lib").rglob("*"))
    assert written == sorted(p.relative_to(tmp_path / "cli") for p in (tmp_path / "cli").rglob("*"))
    for name in written:
        if (tmp_path / "lib" / name).is_file():
            assert (tmp_path / "lib" / name).read_bytes() == (tmp_path / "cli" / name).read_bytes()


def _assert_same_sample(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key, value in a.items():
        if isinstance(value, torch.Tensor):
            assert value.dtype == b[key].dtype and torch.equal(value, b[key]), key
        else:
            assert value == b[key], key


def test_procedural_samples_follow_the_contract():
    ds = build_dataset("synthetic", None, "train", num=5, size=(24, 32), seed=3)
    assert len(ds) == 5
    s = ds[1]
    assert s["id"] == "train_000001" and s["dataset"] == "synthetic"
    assert s["supervision"] == "metric" and s["target_kind"] == "depth"
    assert s["image"].shape == (3, 24, 32) and s["image"].dtype == torch.float32
    assert s["target"].shape == s["mask"].shape == (1, 24, 32)
    assert s["normals"].shape == (3, 24, 32) and s["plane_id"].dtype == torch.int64
    assert s["intrinsics"].shape == (3, 3)
    t = s["target"][s["mask"]]
    assert t.min() > 0.1 and t.max() < 80
    assert ds[0]["id"] == "train_000000"
    _assert_same_sample(ds[1], s)


def test_split_seeds_are_disjoint_and_ids_stable():
    train = build_dataset("synthetic", None, "train", num=3000, seed=0)
    test = build_dataset("synthetic", None, "test", num=3000, seed=0)
    other = build_dataset("synthetic", None, "train", num=3000, seed=1)
    seeds = [{r["seed"] for r in d.rows} for d in (train, test, other)]
    assert not seeds[0] & seeds[1] and not seeds[0] & seeds[2] and not seeds[1] & seeds[2]
    assert [r["id"] for r in test.rows[:2]] == ["test_000000", "test_000001"]
    assert {r["kind"] for r in train.rows} == {"indoor", "outdoor"}


def test_supervision_conversions():
    uts = build_dataset("synthetic", None, "train", num=2, size=(16, 16), supervision="uts")
    metric = build_dataset("synthetic", None, "train", num=2, size=(16, 16))
    a, b = uts[0], metric[0]
    assert a["supervision"] == "uts" and a["target_kind"] == "depth"
    ratio = a["target"][a["mask"]] / b["target"][b["mask"]]
    assert torch.allclose(ratio, ratio[0].expand_as(ratio), rtol=1e-5) and ratio[0] != 1
    utss = build_dataset("synthetic", None, "train", num=2, size=(16, 16), supervision="utss")
    assert utss[0]["target_kind"] == "disparity" and utss[0]["supervision"] == "utss"
    mixed = build_dataset("synthetic", None, "train", num=10, size=(16, 16), uts_ratio=0.3)
    kinds = [mixed[i]["supervision"] for i in range(len(mixed))]
    assert kinds.count("uts") == 3 and kinds.count("utss") == 7


def test_stereo_utss_samples_are_disparity_with_lr_check():
    ds = build_dataset(
        "synthetic", None, "train", num=2, size=(48, 64), supervision="utss", utss_source="stereo"
    )
    s = ds[0]
    assert s["target_kind"] == "disparity" and s["supervision"] == "utss"
    assert 0.2 < s["mask"].float().mean() < 1.0  # some pixels fail matching, most survive
    part = build_dataset(
        "synthetic", None, "train", num=4, size=(32, 32), uts_ratio=0.5, part="utss",
        utss_source="stereo",
    )  # fmt: skip
    assert all(part[i]["target_kind"] == "disparity" for i in range(len(part)))


def test_written_dataset_round_trips_and_equals_procedural(tmp_path):
    options = {"num": 3, "size": (24, 32), "seed": 5, "kinds": ("indoor", "outdoor")}
    path = _make_synthetic()(tmp_path, split="test", stereo=True, progress=False, **options)
    assert path == tmp_path / "data_manifests" / "synthetic" / "test.txt"
    assert (tmp_path / "test" / "depth" / "test_000001.pfm").is_file()
    for extra in ({}, {"supervision": "utss", "utss_source": "stereo"}, {"supervision": "uts"}):
        disk = build_dataset("synthetic", tmp_path, "test", **extra)
        live = build_dataset("synthetic", None, "test", **options, **extra)
        assert len(disk) == len(live) == 3
        for i in range(3):
            _assert_same_sample(disk[i], live[i])
    sky = build_dataset("synthetic", tmp_path, "test")[1]  # outdoor: sky stored as inf, invalid
    assert not sky["mask"].all()
    with pytest.raises(ValueError, match="size"):
        build_dataset("synthetic", tmp_path, "test", size=(32, 32))
    manifest_rows = build_dataset("synthetic", tmp_path, "test").rows
    assert SyntheticDataset.scan(tmp_path, "test") == manifest_rows


def test_stereo_source_without_right_views_is_refused(tmp_path):
    _make_synthetic()(tmp_path, num=1, size=(16, 16), progress=False)
    with pytest.raises(ValueError, match="--stereo"):
        build_dataset("synthetic", tmp_path, "train", supervision="utss", utss_source="stereo")


def test_render_cache_serves_the_same_samples_and_renders_each_scene_once(monkeypatch):
    options = dict(num=6, size=(24, 24), seed=0, kinds=["indoor"], preset="simple")
    fresh = build_dataset("synthetic", None, "train", uts_ratio=0.5, **options)
    cached = build_dataset("synthetic", None, "train", uts_ratio=0.5, cache=True, **options)
    calls = []
    real = synthetic_adapter.render_row
    monkeypatch.setattr(
        synthetic_adapter, "render_row", lambda row, *a: calls.append(row["id"]) or real(row, *a)
    )
    for draw in range(3):  # each draw converts UTS/UTSS anew: same rng, same targets
        rng_fresh, rng_cached = np.random.default_rng(draw), np.random.default_rng(draw)
        for i in range(len(fresh)):
            a, b = fresh.get(i, rng_fresh), cached.get(i, rng_cached)
            for key in ("image", "target", "mask", "intrinsics", "plane_id"):
                assert torch.equal(a[key], b[key]), (draw, i, key)
            b["target"].fill_(-1.0)  # a caller mutating its sample must not reach the cache
    # The uncached set renders at every draw; the cached one once per scene.
    assert len(calls) == 3 * len(fresh) + len(cached)
    assert sorted(set(calls)) == sorted(row["id"] for row in cached.rows)
