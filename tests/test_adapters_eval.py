"""Evaluation adapters read fixtures written in each dataset's exact distributed format."""

from __future__ import annotations

import struct
from pathlib import Path

import h5py
import numpy as np
import pytest
import scipy.io

from gp2.data import build_dataset, manifest, manifest_cli
from gp2.data.io import write_image_rgb
from gp2.data.manifest import manifest_write_path, write_manifest
from gp2.errors import SampleReadError
from gp2.registry import DATASETS
from tests.fixtures.eval_datasets import WRITERS, depth_pattern, invalid_corner, write_fixture

REPO = Path(__file__).resolve().parents[1]
# (adapter, writer options, metres per stored unit: the quantisation of the format)
CASES = [
    ("nyu", {}, 0.0),
    ("tum", {}, 0.0),
    ("sintel", {}, 0.0),
    ("sintel", {"layout": "release"}, 0.0),
    ("eth3d", {}, 0.001),
    ("eth3d_raw", {}, 0.0),
    ("ibims1", {"release": "mat"}, 0.0),
    ("ibims1", {"release": "raw"}, 50.0 / 65535.0),
    ("stanford2d3ds", {}, 1.0 / 512.0),
]
IDS = [
    f"{name}-{opts.get('release', opts.get('layout', ''))}".rstrip("-") for name, opts, _ in CASES
]


@pytest.fixture(autouse=True)
def no_official_lists(tmp_path, monkeypatch):
    """Fixture ids are not the official ones: completeness counts against expected_counts."""
    monkeypatch.setattr(manifest, "OFFICIAL_LIST_DIR", tmp_path / "no_official_lists")


@pytest.fixture(params=CASES, ids=IDS)
def written(request, tmp_path):
    name, options, quantum = request.param
    truth = write_fixture(name, tmp_path / name, **options)
    return name, truth, quantum


def test_every_eval_adapter_has_a_writer_and_declares_its_protocol():
    from gp2.evaluation import PROTOCOLS

    for name in WRITERS:
        adapter = DATASETS.get(name)
        assert (adapter.supervision, adapter.target_kind) == ("metric", "depth")
        assert adapter.protocol == name and name in PROTOCOLS
        assert adapter.name == name


def test_samples_match_the_written_values(written):
    name, truth, _ = written
    dataset = build_dataset(name, truth["root"], truth["split"])
    assert len(dataset) == len(truth["ids"]) == 3
    for index, sample_id in enumerate(truth["ids"]):
        sample = dataset[index]
        assert sample["id"] == sample_id and "/" not in sample_id
        assert (sample["dataset"], sample["supervision"], sample["target_kind"]) == (
            name,
            "metric",
            "depth",
        )
        mask, target = sample["mask"][0].numpy(), sample["target"][0].numpy()
        assert np.array_equal(mask, truth["mask"][sample_id])
        assert not mask.all(), "the fixture's invalid markers must be masked"
        np.testing.assert_allclose(target, truth["depth_m"][sample_id], rtol=1e-6)
        if truth["intrinsics"][sample_id] is None:
            assert "intrinsics" not in sample
        else:
            np.testing.assert_allclose(
                sample["intrinsics"].numpy(), truth["intrinsics"][sample_id], rtol=1e-6, atol=1e-4
            )
        image = sample["image"].numpy().transpose(1, 2, 0)
        assert np.abs(image - truth["image"][sample_id]).max() <= truth["image_atol"] + 1e-6


def test_depth_is_in_metres_and_upright(written):
    """Independent of the writer's bookkeeping: compare with the analytic pattern."""
    name, truth, quantum = written
    dataset = build_dataset(name, truth["root"], truth["split"])
    sample = dataset[0]
    target, mask = sample["target"][0].numpy(), sample["mask"][0].numpy()
    height, width = target.shape
    k = 1 if name == "nyu" else 0  # NYU's first test image is MATLAB index 1
    pattern = depth_pattern(height, width, k)
    # Sintel's far background (1e4 m) is valid data but no part of the pattern.
    valid = ~invalid_corner(height, width) & mask & (truth["depth_m"][sample["id"]] < 100)
    tolerance = quantum / 2 + 1e-5
    assert np.abs(target[valid] - pattern[valid]).max() <= tolerance
    # Left/right and up/down differ by metres, so a flip or transpose cannot pass.
    assert abs(pattern[-1, -1] - pattern[-1, 0]) > 2.9 and abs(pattern[-1, 5] - pattern[0, 5]) > 1.4
    assert not invalid_corner(height, width)[valid].any()
    assert not mask[:3, :2].any() and not mask[height - 2, 1]


def test_truncated_file_raises_with_its_path(written):
    name, truth, _ = written
    dataset = build_dataset(name, truth["root"], truth["split"])
    path = truth["files"][truth["ids"][0]]
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(SampleReadError) as info:
        dataset[0]
    assert str(path) in str(info.value)


def test_partial_download_is_reported(written):
    name, truth, _ = written
    adapter = DATASETS.get(name)
    full = adapter.missing_report(truth["root"], "test")
    assert full.found == 3 and not full.complete  # 3 samples, or 2D-3D-S without area_5b
    assert full.expected == adapter.expected_counts.get("test")
    removed = truth["files"][truth["ids"][-1]]
    removed.unlink()
    report = adapter.missing_report(truth["root"], "test")
    assert report.found == (0 if name == "nyu" else 2)  # NYU keeps every image in one file
    assert any(str(removed) in item for item in report.missing)
    assert f"found {report.found}" in str(report) and str(removed) in str(report)
    with pytest.raises(FileNotFoundError, match="incomplete download"):
        report.raise_if_incomplete()
    # The manifest made before the loss names the missing file when the dataset is built.
    with pytest.raises(FileNotFoundError, match=str(removed.name)):
        build_dataset(name, truth["root"], "test")


def test_report_is_complete_when_the_official_count_is_reached(tmp_path, monkeypatch):
    truth = write_fixture("ibims1", tmp_path)
    adapter = DATASETS.get("ibims1")
    monkeypatch.setattr(adapter, "expected_counts", {"test": 3})
    report = adapter.missing_report(truth["root"], "test")
    assert report.complete and str(report).endswith("found 3 of 3 samples")
    report.raise_if_incomplete()
    assert not adapter.missing_report(tmp_path / "absent", "test").complete


def test_nyu_file_is_matlab_v73_with_reversed_axes(tmp_path):
    truth = write_fixture("nyu", tmp_path)
    mat = tmp_path / "nyu_depth_v2_labeled.mat"
    with pytest.raises(NotImplementedError):
        scipy.io.loadmat(str(mat))  # as with the real file: v7.3 needs an HDF5 reader
    with h5py.File(mat, "r") as f:
        assert f["images"].shape == (4, 3, 640, 480) and f["rawDepths"].shape == (4, 640, 480)
        stored = f["rawDepths"][2]  # MATLAB index 3
    sample = build_dataset("nyu", tmp_path, "test")[truth["ids"].index("0003")]
    assert sample["image"].shape == (3, 480, 640)
    np.testing.assert_array_equal(sample["target"][0].numpy(), stored.T)
    assert truth["ids"] == ["0001", "0003", "0004"]  # MATLAB index 2 is the train image
    assert len(build_dataset("nyu", tmp_path, "train", manifest=_manifest(tmp_path, "nyu"))) == 1


def test_nyu_split_beyond_the_labeled_file_is_reported(tmp_path):
    write_fixture("nyu", tmp_path)
    splits = {"testNdxs": np.array([[1.0], [3.0], [4.0], [99.0]]), "trainNdxs": np.array([[2.0]])}
    scipy.io.savemat(tmp_path / "splits.mat", splits)
    report = DATASETS.get("nyu").missing_report(tmp_path, "test")
    assert report.found == 3 and "holds 4 images; 1 test indices beyond it" in str(report)


def test_sintel_rejects_a_file_without_the_pieh_tag(tmp_path):
    truth = write_fixture("sintel", tmp_path)
    path = truth["files"][truth["ids"][1]]
    path.write_bytes(struct.pack("<f", 1.0) + path.read_bytes()[4:])
    with pytest.raises(SampleReadError, match="PIEH"):
        build_dataset("sintel", tmp_path, "test")[1]


def test_stanford_test_split_is_area_5_and_depth_must_be_16_bit(tmp_path):
    truth = write_fixture("stanford2d3ds", tmp_path)
    assert all(i.startswith("area_5a__") for i in truth["ids"])
    train = build_dataset(
        "stanford2d3ds", tmp_path, "train", manifest=_manifest(tmp_path, "stanford2d3ds")
    )
    assert [train[i]["id"][:7] for i in range(len(train))] == ["area_1_"]
    depth_png = truth["files"][truth["ids"][0]]
    write_image_rgb(depth_png, np.zeros((48, 64, 3), np.uint8))  # an 8-bit PNG in its place
    with pytest.raises(SampleReadError, match="16-bit"):
        build_dataset("stanford2d3ds", tmp_path, "test")[0]


def test_make_manifest_script_writes_the_same_rows(tmp_path):
    truth = write_fixture("tum", tmp_path / "tum")
    path = manifest_cli.make_manifest("tum", truth["root"], "test", tmp_path / "manifests")
    dataset = build_dataset("tum", truth["root"], "test", manifest=path)
    assert [dataset.sample_id(row) for row in dataset.rows] == truth["ids"]


def _manifest(root: Path, name: str) -> Path:
    """Write the ``train`` manifest of ``name`` under ``root`` (fixtures write only ``test``)."""
    adapter = DATASETS.get(name)
    rows = adapter.scan(root, "train")
    path = manifest_write_path(name, "train", root)
    return write_manifest(path, name, "train", adapter.columns, rows)


def test_ibims_raw_masks_are_read_at_their_bit_depth(tmp_path):
    from gp2.data.io import write_png_uint16

    truth = write_fixture("ibims1", tmp_path, release="raw")
    sample_id = truth["ids"][0]
    mask_png = tmp_path / "ibims1_core_raw" / "mask_transp" / f"{sample_id}.png"
    written = np.ones(truth["mask"][sample_id].shape, np.uint16)
    written[-3:, -4:] = 0
    write_png_uint16(mask_png, written)  # 0/1 in 16 bits: a grey-scale decode gives all 0
    sample = build_dataset("ibims1", tmp_path, "test")[truth["ids"].index(sample_id)]
    assert np.array_equal(sample["mask"][0].numpy(), truth["mask"][sample_id])


def test_corrupt_index_file_is_reported_not_raised(tmp_path):
    write_fixture("nyu", tmp_path)
    (tmp_path / "splits.mat").write_bytes(b"MATLAB 5.0 MAT-file, truncated")
    report = DATASETS.get("nyu").missing_report(tmp_path, "test")
    assert report.found == 0 and "splits.mat" in str(report) and not report.complete
