"""Training adapters read each dataset's distributed format: units, orientation, masks, flags."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch

from gp2.data import build_dataset
from gp2.data.adapters import holopix50k, kenburns3d, nyu_raw
from gp2.data.stereo import keep_image
from gp2.errors import SampleReadError
from tests.fixtures import train_datasets as fx

PER_PIXEL = sorted(fx.WRITERS)


def _truncate(path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


@pytest.fixture(params=PER_PIXEL)
def written(request, tmp_path):
    return request.param, fx.write_train_fixture(request.param, tmp_path / request.param)


def test_samples_match_the_written_values(written):
    name, truth = written
    dataset = build_dataset(name, truth["root"], truth["split"])
    assert len(dataset) == len(truth["ids"])
    for index, sample_id in enumerate(truth["ids"]):
        sample = dataset[index]
        assert sample["id"] == sample_id and sample["dataset"] == name
        assert sample["supervision"] == truth["supervision"] == dataset.supervision
        assert sample["target_kind"] == truth["target_kind"] == dataset.target_kind
        mask = truth["mask"][sample_id]
        assert sample["mask"].dtype == torch.bool
        assert torch.equal(sample["mask"][0], torch.from_numpy(mask)), "mask or orientation"
        target = sample["target"][0].numpy()
        np.testing.assert_allclose(target[mask], truth["target"][sample_id][mask], rtol=1e-6)
        assert np.all(target[~mask] == 0) and np.isfinite(target).all()
        image = sample["image"].permute(1, 2, 0).numpy()
        expected_image = truth["image"][sample_id]
        assert np.abs(image - expected_image).mean() < truth["image_atol"]
        K = truth["intrinsics"][sample_id]
        if K is None:
            assert "intrinsics" not in sample
        else:
            np.testing.assert_allclose(sample["intrinsics"].numpy(), K, rtol=1e-6)


def test_ids_are_stable_across_instances(written):
    name, truth = written
    first = [build_dataset(name, truth["root"], truth["split"])[i]["id"] for i in range(2)]
    again = [build_dataset(name, truth["root"], truth["split"])[i]["id"] for i in range(2)]
    assert first == again == truth["ids"][:2]


def test_truncated_file_raises_with_its_path_or_is_skipped_and_counted(written):
    name, truth = written
    broken = truth["file"][truth["ids"][0]]
    _truncate(broken)
    with pytest.raises(SampleReadError, match=broken.name) as info:
        build_dataset(name, truth["root"], truth["split"])[0]
    assert info.value.path == broken
    skipping = build_dataset(name, truth["root"], truth["split"], on_error="skip")
    sample = skipping[0]
    assert sample["num_skipped"] == 1 and sample["id"] == truth["ids"][1]


def test_missing_file_named_with_its_manifest_line(tmp_path):
    truth = fx.write_redweb(tmp_path / "rw", num=3)
    truth["file"][truth["ids"][1]].unlink()
    with pytest.raises(FileNotFoundError, match=r"sample 2 \(rd\).*1001\.png"):
        build_dataset("redweb", truth["root"], "train")


def test_megadepth_scan_drops_ordinal_maps_and_read_refuses_them(tmp_path):
    truth = fx.write_megadepth(tmp_path / "md", num=2)
    dataset = build_dataset("megadepth", truth["root"], "train")
    assert len(dataset) == 2  # the third h5 holds negative (ordinal) values
    ordinal = next((tmp_path / "md").glob("0002/dense0/depths/*.h5"))
    with pytest.raises(SampleReadError, match="ordinal"):
        dataset.read({"image": "x.jpg", "depth": str(ordinal.relative_to(truth["root"]))})


def test_diml_indoor_lists_only_complete_pairs_and_splits(tmp_path):
    truth = fx.write_diml_indoor(tmp_path / "diml", num=2)
    assert len(build_dataset("diml_indoor", truth["root"], "train")) == 2
    with pytest.raises(ValueError, match="train_lr"):
        fx.make_manifest("diml_indoor", truth["root"], "validation")


def test_diml_outdoor_confidence_threshold_is_configurable(tmp_path):
    truth = fx.write_diml_outdoor(tmp_path / "dimlo", num=1)
    strict = build_dataset("diml_outdoor", truth["root"], "train")[0]["mask"]
    loose = build_dataset("diml_outdoor", truth["root"], "train", min_confidence=0.0)[0]["mask"]
    assert int(loose.sum()) - int(strict.sum()) == 12  # the low-confidence column (12 rows)


def test_taskonomy_split_csv_with_bare_cr_and_omnidata_layout(tmp_path):
    assert b"\r" in fx.TASKONOMY_CSV.encode() and b"\n" not in fx.TASKONOMY_CSV.encode()
    for layout in ("original", "omnidata"):
        truth = fx.write_taskonomy(tmp_path / layout, num=2, layout=layout)
        train = build_dataset("taskonomy", truth["root"], "tiny_train")
        assert [train[i]["id"] for i in range(len(train))] == truth["ids"] and all(
            "allensville" in i for i in truth["ids"]
        )
        fx.make_manifest("taskonomy", truth["root"], "tiny_val")
        assert len(build_dataset("taskonomy", truth["root"], "tiny_val")) == 1
        fx.make_manifest("taskonomy", truth["root"], "all")
        assert len(build_dataset("taskonomy", truth["root"], "all")) == 3


def test_taskonomy_metres_and_max_depth(tmp_path):
    truth = fx.write_taskonomy(tmp_path / "t", num=1)
    sample = build_dataset("taskonomy", truth["root"], "tiny_train", max_depth_m=3.0)[0]
    assert float(sample["target"][sample["mask"]].max()) <= 3.0
    top_left_valid = truth["target"][truth["ids"][0]][3, 0]  # 1 m + row offset, 1/512 m steps
    assert abs(top_left_valid - (1.0 + 1.5 * 3 / 15)) < 1 / 1024


def test_exr_decoder_reads_zip_and_raw_chunks_exactly(tmp_path):
    values = np.random.default_rng(0).uniform(0, 5e4, (37, 23)).astype(np.float32)
    values[5, 7] = np.inf
    for compression in (0, 3):
        path = tmp_path / f"d{compression}.exr"
        fx.write_exr(path, values, compression=compression)
        np.testing.assert_array_equal(kenburns3d.read_exr_depth(path), values)


def test_kenburns_intrinsics_follow_the_fov(tmp_path):
    truth = fx.write_kenburns3d(tmp_path / "kb", num=1, height=16, width=20)
    K = build_dataset("kenburns3d", truth["root"], "train")[0]["intrinsics"]
    assert math.isclose(2 * math.degrees(math.atan(10 / float(K[0, 0]))), 84.527916, rel_tol=1e-6)
    assert float(K[0, 2]) == 9.5 and float(K[1, 2]) == 7.5


def test_nyu_raw_pgm_is_byte_swapped(tmp_path):
    raw = np.array([[800, 2047], [1, 600]], np.uint16)
    fx.write_pgm_kinect(tmp_path / "d.pgm", raw)
    np.testing.assert_array_equal(nyu_raw.read_netpbm(tmp_path / "d.pgm", True), raw)
    assert nyu_raw.read_netpbm(tmp_path / "d.pgm")[0, 0] == 0x2003  # 800 big-endian


def test_nyu_raw_pairs_nearest_rgb_and_registers_depth(tmp_path):
    truth = fx.write_nyu_raw(tmp_path / "nyu", num=3)
    dataset = build_dataset("nyu_raw", truth["root"], "train")
    assert [(r["image"].split("/")[1], r["depth"].split("/")[1]) for r in dataset.rows] == truth[
        "pairs"
    ]
    sample = dataset[0]
    assert sample["supervision"] == "metric" and sample["id"].startswith("bedroom_0001__d-")
    depth, mask = sample["target"][0].numpy(), sample["mask"][0].numpy()
    near, far = 351.3 / (1092.5 - fx.NYU_NEAR_RAW), 351.3 / (1092.5 - fx.NYU_FAR_RAW)
    assert not mask[:90].any() and mask[200:400, 100:200].all() and mask[200:400, 450:550].all()
    np.testing.assert_allclose(depth[200:400, 100:200], near, rtol=1e-6)
    np.testing.assert_allclose(depth[200:400, 450:550], far, rtol=1e-6)
    row = 240  # the edge moves by the baseline: a disocclusion gap between near and far
    edge_near = _projected_column(fx.NYU_EDGE_COL - 1, row, near)
    edge_far = _projected_column(fx.NYU_EDGE_COL, row, far)
    assert edge_far - edge_near > 5
    cols = np.arange(640)
    valid = mask[row]
    assert np.all(depth[row, valid & (cols < edge_near - 1.5)] == np.float32(near))
    assert not valid[int(edge_near + 1.5) : int(edge_far - 1.5)].any()
    assert np.all(depth[row, valid & (cols > edge_far + 1.5)] == np.float32(far))
    image = sample["image"].numpy()
    assert image[0, 240, 100] > 0.7 and image[0, 240, 540] < 0.05  # red left, not right
    assert image[2, 400, 320] > 0.5 and image[2, 100, 320] < 0.05  # blue bottom, not top
    np.testing.assert_allclose(sample["intrinsics"].numpy(), nyu_raw.K_RGB, rtol=1e-6)


def _projected_column(u: int, v: int, z: float) -> float:
    """Where depth pixel (u, v) at z lands in RGB, distortion aside (it is ~0 near the centre)."""
    K_d, K_rgb = nyu_raw.K_DEPTH, nyu_raw.K_RGB
    point = np.array([(u - K_d[0, 2]) * z / K_d[0, 0], (v - K_d[1, 2]) * z / K_d[1, 1], z])
    moved = nyu_raw.R_DEPTH_TO_RGB @ point + nyu_raw.T_DEPTH_TO_RGB
    return moved[0] * K_rgb[0, 0] / moved[2] + K_rgb[0, 2]


def test_nyu_raw_uts_ratio_options_split_per_sample(tmp_path):
    truth = fx.write_nyu_raw(tmp_path / "nyu", num=3)
    uts = build_dataset("nyu_raw", truth["root"], "train", uts_ratio=1 / 3, part="uts")
    utss = build_dataset("nyu_raw", truth["root"], "train", uts_ratio=1 / 3, part="utss")
    assert (len(uts), len(utss)) == (1, 2)
    assert uts[0]["supervision"] == "uts" and utss[0]["target_kind"] == "disparity"


def test_nyu_raw_truncated_pgm_names_the_file(tmp_path):
    truth = fx.write_nyu_raw(tmp_path / "nyu", num=2)
    broken = truth["scene"] / truth["pairs"][0][1]
    _truncate(broken)
    with pytest.raises(SampleReadError, match="truncated") as info:
        build_dataset("nyu_raw", truth["root"], "train")[0]
    assert info.value.path == broken
    assert build_dataset("nyu_raw", truth["root"], "train", on_error="skip")[0]["num_skipped"] == 1


def test_holopix_filter_cache_and_ids(tmp_path, monkeypatch):
    truth = fx.write_holopix50k(tmp_path / "hp", num=2)
    monkeypatch.delenv("GP2_CACHE_DIR", raising=False)
    fx.make_manifest("holopix50k", truth["root"], "train")  # runs the stereo matcher
    dataset = build_dataset("holopix50k", truth["root"], "train")
    assert [dataset[i]["id"] for i in range(len(dataset))] == truth[
        "ids"
    ]  # the flat pair was filtered out
    assert truth["dropped_id"] not in "".join(r["left"] for r in dataset.rows)
    cached = sorted((truth["root"] / "gp2_disparity_cache" / "train").glob("*.npz"))
    assert len(cached) == 3 and all(p.name.startswith("-Lc-") for p in cached)

    def no_matching(*args, **kwargs):
        raise AssertionError("the cache should have served this pair")

    monkeypatch.setattr(holopix50k, "disparity_from_stereo", no_matching)
    sample = dataset[0]
    assert sample["supervision"] == "utss" and sample["target_kind"] == "disparity"
    valid = sample["mask"][0].numpy()
    disparity = sample["target"][0].numpy()
    truth_px = truth["target"][truth["ids"][0]]
    assert valid.mean() > 0.85 and keep_image(disparity, valid)[0]  # measured 86.8 %
    assert np.mean(np.abs(disparity - truth_px)[valid] > 1.0) < 0.015  # measured 0.9 %


def test_holopix_recomputes_a_truncated_cache_and_names_a_truncated_view(tmp_path, monkeypatch):
    truth = fx.write_holopix50k(tmp_path / "hp", num=2)
    monkeypatch.delenv("GP2_CACHE_DIR", raising=False)
    fx.make_manifest("holopix50k", truth["root"], "train")
    dataset = build_dataset("holopix50k", truth["root"], "train")
    before = dataset[0]["target"].clone()
    _truncate(dataset.cache_file(dataset.rows[0]))
    assert torch.equal(dataset[0]["target"], before)
    broken = truth["file"][truth["ids"][1]]
    _truncate(broken)
    with pytest.raises(SampleReadError, match=broken.name):
        dataset[1]
    assert build_dataset("holopix50k", truth["root"], "train", on_error="skip")[1]["num_skipped"]


def test_bit_depths_are_asserted(tmp_path):
    diml = fx.write_diml_indoor(tmp_path / "diml", num=2)
    depth_file = diml["file"][diml["ids"][0]]
    assert cv2.imwrite(str(depth_file), np.full((12, 16), 7, np.uint8))  # an 8-bit "depth"
    with pytest.raises(SampleReadError, match="16-bit"):
        build_dataset("diml_indoor", diml["root"], "train")[0]
    redweb = fx.write_redweb(tmp_path / "rw", num=2)
    rd_file = redweb["file"][redweb["ids"][0]]
    assert cv2.imwrite(str(rd_file), np.full((12, 16), 7000, np.uint16))  # a 16-bit "RD"
    with pytest.raises(SampleReadError, match="uint8"):
        build_dataset("redweb", redweb["root"], "train")[0]


def test_zbuffer_keeps_the_nearest_depth_per_pixel():
    rng = np.random.default_rng(0)
    flat = rng.integers(0, 50, 400)
    depth = rng.uniform(0.1, 9.0, 400).astype(np.float32)
    expected = np.zeros(60, np.float32)
    for pixel in range(60):
        hits = depth[flat == pixel]
        expected[pixel] = hits.min() if hits.size else 0.0
    np.testing.assert_array_equal(nyu_raw.zbuffer_nearest(flat, depth, 60), expected)
