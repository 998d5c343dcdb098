"""Folders of one's own data (gp2/data/adapters/_folderbase.py): the three adapters read their
files exactly, the stereo folder goes through the stereo pass, bad folders fail in one line
naming the file and the fix, and a config mixing a folder with the MiDaS mix trains."""

from __future__ import annotations

import pickle
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from gp2.cli import exit_code, one_line
from gp2.config import load_config
from gp2.data import build_dataset
from gp2.data.adapters import holopix50k
from gp2.data.adapters._folderbase import list_rows, load_declaration
from gp2.data.adapters.depth_folder import DepthFolder
from gp2.data.adapters.stereo_folder import StereoFolder
from gp2.data.io import read_image_rgb, write_png_uint16
from gp2.data.stereo import bad_pixel_rate, disparity_from_stereo
from gp2.engine.trainer import Trainer
from gp2.errors import ConfigError, SampleReadError
from tests.fixtures import train_datasets as fx

REPO = Path(__file__).resolve().parents[1]
MAKE_MANIFEST = REPO / "scripts" / "make_manifest.py"


def _assert_serves(dataset, truth) -> None:
    """Every sample equals the files bit for bit: target, mask, intrinsics, image."""
    assert [dataset[i]["id"] for i in range(len(dataset))] == truth["ids"]
    for index, sample_id in enumerate(truth["ids"]):
        sample = dataset[index]
        mask = truth["mask"][sample_id]
        np.testing.assert_array_equal(sample["mask"][0].numpy(), mask)
        np.testing.assert_array_equal(sample["target"][0].numpy(), truth["target"][sample_id])
        np.testing.assert_array_equal(
            sample["image"].permute(1, 2, 0).numpy(), truth["image"][sample_id]
        )
        K = truth["intrinsics"][sample_id]
        assert ("intrinsics" in sample) == (K is not None)
        if K is not None:
            np.testing.assert_array_equal(sample["intrinsics"].numpy(), K)
        assert sample["supervision"] == truth["supervision"]
        assert sample["target_kind"] == truth["target_kind"]


@pytest.mark.parametrize("intrinsics", ["per_image", "folder", "none"])
def test_depth_folder_serves_every_format_exactly(tmp_path, intrinsics):
    truth = fx.write_depth_folder(tmp_path / "d", num=4, intrinsics=intrinsics)
    dataset = build_dataset("depth_folder", truth["root"], "train")
    assert [Path(r["depth"]).suffix for r in dataset.rows] == [".png", ".pfm", ".npy", ".exr"]
    _assert_serves(dataset, truth)
    # The truth is the files' values in metres, the holes where the files and the mask say.
    sample_id = truth["ids"][0]
    stored = cv2.imread(str(truth["file"][sample_id]), cv2.IMREAD_UNCHANGED)
    mask = truth["mask"][sample_id]
    np.testing.assert_array_equal(truth["target"][sample_id][mask], stored[mask] / np.float32(1e3))
    assert not mask[stored == fx.FOLDER_INVALID].any() and not mask[stored == 0].any()


@pytest.mark.parametrize(("unit", "per_metre"), [("m", 1.0), ("cm", 100.0), ("1/5000 m", 5000.0)])
def test_depth_folder_units(tmp_path, unit, per_metre):
    truth = fx.write_depth_folder(tmp_path / "d", num=2, unit=unit, values_per_metre=per_metre)
    sample = build_dataset("depth_folder", truth["root"], "train")[0]  # a PNG: values rounded
    error_m = np.abs(sample["target"][0].numpy() - fx.depth_pattern(12, 16, 0))
    assert error_m[sample["mask"][0].numpy()].max() <= 0.5 / per_metre + 1e-6
    _assert_serves(build_dataset("depth_folder", truth["root"], "train"), truth)


def test_a_uts_depth_folder_needs_no_unit_and_serves_uts(tmp_path):
    truth = fx.write_depth_folder(tmp_path / "d", num=2)
    (truth["root"] / "dataset.yaml").write_text("kind: depth\nsupervision: uts\n")
    sample = build_dataset("depth_folder", truth["root"], "train")[0]
    assert sample["supervision"] == "uts"
    stored = cv2.imread(str(truth["file"][truth["ids"][0]]), cv2.IMREAD_UNCHANGED)
    mask = truth["mask"][truth["ids"][0]] & (stored != fx.FOLDER_INVALID)
    np.testing.assert_array_equal(
        sample["target"][0].numpy()[mask], stored[mask].astype(np.float32)
    )


def test_disparity_folder_serves_every_format_exactly(tmp_path):
    truth = fx.write_disparity_folder(tmp_path / "p", num=5)
    dataset = build_dataset("disparity_folder", truth["root"], "train")
    _assert_serves(dataset, truth)
    targets = [truth["target"][i][truth["mask"][i]] for i in truth["ids"]]
    assert any((t < 0).any() for t in targets) and all((t == 0).any() for t in targets)


def test_stereo_folder_gives_the_stereo_pass_disparity_within_its_tolerance(tmp_path, monkeypatch):
    monkeypatch.delenv("GP2_CACHE_DIR", raising=False)
    truth = fx.write_stereo_folder(tmp_path / "s")
    fx.make_manifest("stereo_folder", truth["root"], "train")
    dataset = build_dataset("stereo_folder", truth["root"], "train")
    assert [dataset[i]["id"] for i in range(len(dataset))] == truth["ids"]  # seed 2 dropped
    cached = sorted((truth["root"] / ".gp2_cache" / "stereo_folder").glob("*.npz"))
    assert [p.name.split(".")[0] for p in cached] == ["pair_0", "pair_1", "pair_2", "pair_3"]

    def no_matching(*args, **kwargs):
        raise AssertionError("the cache should have served this pair")

    monkeypatch.setattr(holopix50k, "disparity_from_stereo", no_matching)
    rates, fractions = [], []
    for index, sample_id in enumerate(truth["ids"]):
        sample = dataset[index]
        assert sample["supervision"] == "utss" and sample["target_kind"] == "disparity"
        disparity, valid = sample["target"][0].numpy(), sample["mask"][0].numpy()
        left, right = (
            read_image_rgb(truth["root"] / v / f"{sample_id}.png") for v in ("left", "right")
        )
        expected, expected_valid = disparity_from_stereo(left, right)  # the stereo pass itself
        np.testing.assert_array_equal(valid, expected_valid)
        np.testing.assert_array_equal(disparity, expected)
        scored = valid & truth["mask"][sample_id]  # the sky has no ground truth
        rates.append(bad_pixel_rate(disparity, scored, truth["target"][sample_id]))
        fractions.append(valid.mean())
    # tests/test_stereo.py's tolerance on rendered pairs: bad-2 below 0.6 % on average and
    # 1.5 % on the worst image, 93 % of the pixels kept. Measured here: 0.46 %, 0.71 %, 95.8 %.
    assert np.mean(rates) < 0.006 and max(rates) < 0.015, rates
    assert np.mean(fractions) > 0.93


def test_stereo_settings_of_the_declaration_get_their_own_cache_and_scan(tmp_path, monkeypatch):
    monkeypatch.delenv("GP2_CACHE_DIR", raising=False)
    truth = fx.write_stereo_folder(tmp_path / "s", seeds=(0,))
    fx.make_manifest("stereo_folder", truth["root"], "train")
    loose = build_dataset("stereo_folder", truth["root"], "train")[0]["mask"]
    (truth["root"] / "dataset.yaml").write_text("kind: stereo\nstereo: {lr_threshold_px: 0.25}\n")
    fx.make_manifest("stereo_folder", truth["root"], "train")
    strict = build_dataset("stereo_folder", truth["root"], "train")[0]["mask"]
    assert strict.sum() < loose.sum() and not (strict & ~loose).any()
    assert len(list((truth["root"] / ".gp2_cache" / "stereo_folder").glob("pair_0.*.npz"))) == 2


def _cli_line(err: BaseException) -> tuple[int | None, str]:
    """What ``gp2.cli.run`` prints for ``err`` (its exit code and its one line)."""
    return exit_code(err), one_line(err)


def test_make_manifest_names_the_file_and_the_fix_for_a_missing_pair_a_size_or_a_unit(tmp_path):
    truth = fx.write_depth_folder(tmp_path / "d", num=3, formats=("png",))
    root, first = truth["root"], truth["file"][truth["ids"][0]]
    first.unlink()
    with pytest.raises(FileNotFoundError) as info:
        DepthFolder.scan_items(root, "train")
    code, line = _cli_line(info.value)
    assert code == 7 and str(root / "images" / "hall" / "0000.png") in line
    assert "has no depth map depth/hall/0000.png" in line and "add it" in line
    write_png_uint16(first, np.ones((6, 8), np.uint16))  # back, at half the image's size
    command = [sys.executable, str(MAKE_MANIFEST), "depth_folder", "--root", str(root)]
    done = subprocess.run([*command, "--workers", "2"], capture_output=True, text=True, timeout=300)
    errors = [line for line in done.stderr.splitlines() if line.startswith("error: ")]
    assert done.returncode == 6 and len(errors) == 1, done.stderr  # raised in a worker, whole
    assert str(first) in errors[0] and "6x8 but its image 0000.png is 12x16" in errors[0]
    assert "save it on its image's pixel grid" in errors[0]
    (root / "dataset.yaml").write_text("kind: depth\nsupervision: metric\nunit: inch\n")
    with pytest.raises(ConfigError) as info:
        DepthFolder.scan_items(root, "train")
    code, line = _cli_line(info.value)
    assert code == 3 and str(root / "dataset.yaml") in line and "unit 'inch' is unknown" in line
    assert "m, dm, cm, mm or 1/N m" in line


def test_a_stereo_pair_of_two_sizes_is_named(tmp_path):
    truth = fx.write_stereo_folder(tmp_path / "s", seeds=(0,))
    right = truth["root"] / "right" / "pair_0.png"
    cv2.imwrite(str(right), np.zeros((64, 90, 3), np.uint8))
    with pytest.raises(SampleReadError) as info:
        StereoFolder.scan(truth["root"], "train")
    code, line = _cli_line(info.value)
    assert code == 6 and str(right) in line and "its left view pair_0.png is (64, 96)" in line
    assert "one size" in line


def test_the_layout_rules_each_refuse_in_one_line(tmp_path):
    truth = fx.write_depth_folder(tmp_path / "d", num=2, formats=("png",))
    root, parts = truth["root"], DepthFolder.parts
    assert len(list_rows(root, parts)) == 2

    def refused(error: type, match: str) -> None:
        with pytest.raises(error, match=match) as info:
            list_rows(root, parts)
        assert "\n" not in str(info.value)

    np.save(root / "depth" / "hall" / "0000.npy", np.ones((12, 16), np.float32))
    refused(ValueError, r"0000\.npy and .*0000\.png are two depth maps of one name: keep one")
    (root / "depth" / "hall" / "0000.npy").unlink()
    (root / "depth" / "hall" / "notes.txt").write_text("x")
    refused(ValueError, r"notes\.txt: a depth map is \.png or \.npy or \.pfm or \.exr")
    (root / "depth" / "hall" / "notes.txt").unlink()
    (root / "depth" / "hall" / ".DS_Store").write_text("x")  # hidden files are no samples
    (root / "masks" / "yard" / "0001.png").unlink()
    refused(FileNotFoundError, r"0001\.png has no mask masks/yard/0001\.png: add it")
    fx._write_gray(root / "masks" / "yard" / "0001.png", np.ones((12, 16), np.uint8))
    fx._write_k(root / "intrinsics.txt", np.eye(3))
    refused(ValueError, r"holds intrinsics\.txt and intrinsics/: keep one")
    (root / "intrinsics.txt").unlink()
    write_png_uint16(root / "depth" / "lone.png", np.ones((12, 16), np.uint16))
    refused(FileNotFoundError, r"lone\.png has no image images/lone\.jpg\|\.jpeg\|\.png")
    with pytest.raises(ValueError, match="one split, 'train'"):
        DepthFolder.scan_items(root, "val")


@pytest.mark.parametrize(
    ("declaration", "match"),
    [
        ("kind: depth\nsupervision: metric\nunti: mm\n", "Did you mean 'unit'"),
        ("kind: disparity\n", "kind: disparity is no depth folder; name it disparity_folder"),
        ("kind: depth\nsupervision: utss\nunit: mm\n", "supervision: metric .* or uts"),
        ("kind: depth\nsupervision: metric\n", "metric depth needs the unit"),
        ("kind: depth\nsupervision: uts\nstereo: {block_size: 3}\n", "settings of stereo"),
    ],
)
def test_the_declaration_is_strict(tmp_path, declaration, match):
    (tmp_path / "dataset.yaml").write_text(declaration)
    with pytest.raises(ConfigError, match=match) as info:
        load_declaration(tmp_path, "depth")
    assert str(tmp_path / "dataset.yaml") in str(info.value) and "\n" not in str(info.value)


def test_stereo_settings_are_checked_against_the_stereo_pass(tmp_path):
    (tmp_path / "dataset.yaml").write_text("kind: stereo\nstereo: {num_disparity: 64}\n")
    with pytest.raises(ConfigError, match="Did you mean 'num_disparities'"):
        load_declaration(tmp_path, "stereo")
    (tmp_path / "dataset.yaml").write_text("kind: stereo\nfilter: {min_range: 4}\n")
    with pytest.raises(ConfigError, match="Did you mean 'min_range_px'"):
        load_declaration(tmp_path, "stereo")
    with pytest.raises(FileNotFoundError, match="dataset.yaml is missing.*kind: stereo"):
        StereoFolder.scan_items(tmp_path / "nowhere", "train")


def test_a_map_resized_after_the_scan_is_named_when_read(tmp_path):
    truth = fx.write_depth_folder(tmp_path / "d", num=2, formats=("npy",))
    dataset = build_dataset("depth_folder", truth["root"], "train")
    np.save(truth["file"][truth["ids"][1]], np.ones((12, 15), np.float32))
    with pytest.raises(SampleReadError, match="12x15 but its image 0001.png is 12x16"):
        dataset[1]
    assert build_dataset("depth_folder", truth["root"], "train", on_error="skip")[1]["num_skipped"]


def test_a_read_error_crosses_a_process_boundary_whole():
    error = pickle.loads(pickle.dumps(SampleReadError("/data/a.png", "truncated")))
    assert (error.path, error.reason, str(error)) == (Path("/data/a.png"), "truncated",
                                                       "/data/a.png: truncated")  # fmt: skip


class RecordingTrainer(Trainer):
    """Records which datasets each batch drew from."""

    def train_step(self, batch):
        self.drawn.extend(batch["dataset"])
        return super().train_step(batch)


def test_the_midas_mix_with_a_depth_folder_trains(tmp_path):
    roots = {}
    for name in ("diml_indoor", "redweb", "megadepth", "stereo_movies", "depth_folder"):
        roots[name] = fx.write_train_fixture(name, tmp_path / name)["root"]
    overrides = [f"data.roots.{name}={root}" for name, root in roots.items()] + [
        f"train.run_dir={tmp_path / 'run'}",
        "train.max_steps=2",
        "train.batch_size=8",
        "train.device=cpu",
        "train.log_every=1",
        "train.save_every=0",
        "train.image_every=0",
        "train.progress=false",
        "data.num_workers=0",
        "data.crop_size=[64,64]",
        "data.transform.resize_shorter=64",
        "data.train.4.weight=4",  # the folder in every batch, so the test sees it served
        "model.pretrained=null",  # offline: random encoder weights
        "eval.sets=[]",
    ]
    cfg = load_config("mix_own_folder", overrides)
    assert [spec.name for spec in cfg.data.train][-1] == "depth_folder"
    assert cfg.model == load_config("mix_midas_lite0", ["model.pretrained=null"]).model
    trainer = RecordingTrainer(cfg)
    trainer.drawn = []
    summary = trainer.fit()
    assert summary["step"] == 2 and summary["num_nonfinite"] == 0
    assert "depth_folder" in trainer.drawn and len(set(trainer.drawn)) >= 2
    assert (tmp_path / "run" / "last.pt").is_file()
    assert all(torch.isfinite(p).all() for p in trainer.model.parameters())
