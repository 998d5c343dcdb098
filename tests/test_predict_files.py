"""Predicting on image files never loses data and is right by default (gp2/predict.py).

The command-line scenarios run ``scripts/predict.py`` as a user types it, side by side in one
fixture (each process spends seconds importing torch); the rest call the library.
"""

from __future__ import annotations

import errno
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from gp2.cli import EXIT_CODES
from gp2.data.io import read_image_rgb, read_png_uint16, write_image_rgb
from gp2.errors import BadSamplesError
from gp2.evaluation.report import colorize_depth, depth_colorbar, prediction_picture
from gp2.models import build_model, load_model, predict, save_model
from gp2.models.io import DEFAULT_SHORT_SIDE, InputSize, choose_short_side
from gp2.predict import (
    INDEX_NAME,
    MEANINGS,
    PredictionIndex,
    PredictSettings,
    find_inputs,
    focal_pixels,
    fov_degrees,
    iter_batches,
    plan_outputs,
    predict_files,
)
from gp2.provenance import sha256_file
from gp2.structures import PredictionSpace

REPO = Path(__file__).resolve().parents[1]
CODE = {label: code for _, code, label in EXIT_CODES}
TRAINED = {"crop_size": [32, 32], "short_side": 32}  # the demo's training resolution


def random_image(path: Path, seed: int, size=(40, 56)) -> Path:
    write_image_rgb(path, np.random.default_rng(seed).integers(0, 255, (*size, 3), dtype=np.uint8))
    return path


def predict_cli(commands, cwd: Path, *argv: str):
    """``python scripts/predict.py --no-progress ARGV`` in ``cwd``, as typed."""
    return commands.run(["scripts/predict.py", "--no-progress", *argv], cwd=cwd)


def error_line(result) -> str:
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr[-2000:]
    return lines[0]


def tree(folder: Path) -> dict[str, bytes]:
    return {
        p.relative_to(folder).as_posix(): p.read_bytes() for p in folder.rglob("*") if p.is_file()
    }


@pytest.fixture(scope="module")
def cli(tmp_path_factory, commands):
    """Five user sessions, run side by side; each returns what it needs checked."""
    root = tmp_path_factory.mktemp("cli")
    torch.manual_seed(0)
    save_model(root / "demo.pt", build_model("tiny_lrn").eval(), input_size=TRAINED)
    photos = root / "photos"
    for seed, name in enumerate(["x.jpg", "x.png", "scan.1.png", "scan.2.png"]):
        random_image(photos / name, seed)
    (photos / "corrupt.jpg").write_bytes(b"\xff\xd8\xff\xe0 not really a JPEG")
    random_image(root / "more" / "y.png", 7)
    random_image(root / "other" / "x.png", 8)
    random_image(root / "x.png", 9)  # a source outside --out, reachable through a glob's ..
    (root / "data" / "a").mkdir(parents=True)
    ckpt = ["--checkpoint", "demo.pt"]

    def mixed_folder_then_more():
        first = predict_cli(commands, root, *ckpt, "--input", "photos", "--out", "pred")
        second = predict_cli(
            commands, root, *ckpt, "--input", "more", "--out", "pred", "--space", "disparity"
        )
        clash = predict_cli(commands, root, *ckpt, "--input", "other", "--out", "pred")
        return first, second, clash

    def run(*argv: str):
        return predict_cli(commands, root, *ckpt, *argv)

    sessions = {
        "mixed": mixed_folder_then_more,
        "out_is_input": lambda: run("--input", "photos", "--out", "photos"),
        "dotdot": lambda: run("--input", "data/*/../../x.png", "--out", "dd"),
        "fov0": lambda: run("--input", "photos", "--out", "f0", "--fov", "0"),
        "none": lambda: run("--input", "nothing/*.png", "--out", "n"),
    }
    before = tree(root)
    results = {name: session() for name, session in sessions.items()}
    return root, before, results


def test_same_stem_inputs_get_their_own_outputs_and_a_bad_image_is_skipped(cli):
    root, _, results = cli
    first = results["mixed"][0]
    assert first.returncode == CODE["unreadable samples"], first.stderr[-2000:]
    line = error_line(first)  # the summary: names the bad image; the good ones are written
    assert "1 of 5 images were skipped" in line and "corrupt.jpg" in line
    assert "wrote 4 of 5 predictions" in first.stdout
    index = json.loads((root / "pred" / INDEX_NAME).read_text())
    names = ["scan.1.png", "scan.2.png", "x.jpg", "x.png"]
    assert sorted(index["images"])[:4] == names
    model = load_model(root / "demo.pt")
    for name in names:
        entry = index["images"][name]
        assert entry["complete"] and entry["space"] == "depth"
        assert entry["meaning"] == MEANINGS[PredictionSpace.DEPTH]
        depth = np.load(root / "pred" / f"{name}.npy")
        expected = predict(model, read_image_rgb(root / "photos" / name), short_side=32)
        np.testing.assert_allclose(depth, expected["depth"].numpy(), rtol=1e-4)
        # The 16-bit PNG is this very map, on the mapping its entry names.
        levels = read_png_uint16(root / "pred" / entry["files"]["png16"]).astype(np.float64)
        low, high = entry["png_min"], entry["png_max"]
        assert np.abs(low + levels / 65535 * (high - low) - depth).max() <= (high - low) / 65535
    run = index["runs"][0]
    assert run["short_side"] == 32 and "training resolution" in run["short_side_source"]
    assert run["model_file_sha256"] == sha256_file(root / "demo.pt")
    assert {"commit", "versions", "date"} <= set(run["provenance"])
    assert [s["source"] for s in run["skipped"]] == [str(root / "photos" / "corrupt.jpg")]
    assert "network short side 32 px (the checkpoint's training resolution)" in first.stdout


def test_a_second_run_merges_into_the_index_and_another_image_is_never_replaced(cli):
    root, _, results = cli
    _, second, clash = results["mixed"]
    assert second.returncode == 0, second.stderr[-2000:]
    index = json.loads((root / "pred" / INDEX_NAME).read_text())
    assert len(index["runs"]) == 2 and index["images"]["y.png"]["run"] == 1
    assert index["images"]["y.png"]["space"] == "disparity"
    assert index["images"]["x.png"]["run"] == 0  # the first run's maps still convert back
    # other/x.png would take photos/x.png's outputs: refused in one line, nothing touched.
    assert clash.returncode == CODE["bad input"]
    line = error_line(clash)
    assert "photos/x.png" in line and "pick another --out" in line
    assert json.loads((root / "pred" / INDEX_NAME).read_text()) == index


def test_out_in_the_input_folder_is_refused_before_any_write(cli):
    root, before, results = cli
    result = results["out_is_input"]
    assert result.returncode == CODE["bad input"]
    assert "is the input folder" in error_line(result)
    now = tree(root / "photos")
    assert now == {k[len("photos/") :]: v for k, v in before.items() if k.startswith("photos/")}


def test_a_glob_through_dotdot_writes_inside_out_only(cli):
    root, before, results = cli
    assert results["dotdot"].returncode == 0, results["dotdot"].stderr[-2000:]
    assert (root / "x.png").read_bytes() == before["x.png"]  # the source is untouched
    assert sorted(tree(root / "dd")) == [INDEX_NAME, "x.png.npy", "x.png.png", "x.png_vis.png"]


def test_a_bad_fov_and_no_images_are_refused_before_any_output(cli):
    root, _, results = cli
    assert results["fov0"].returncode == 2 and "field of view" in results["fov0"].stderr
    assert not (root / "f0").exists()
    none = results["none"]
    assert none.returncode == CODE["missing file"] and "no images found" in error_line(none)
    assert not (root / "n").exists()


@pytest.mark.parametrize("text", ["0", "-5", "180", "200", "nan", "inf", "wide"])
def test_fov_must_be_finite_and_inside_0_180(text):
    with pytest.raises(Exception, match="field of view"):
        fov_degrees(text)


@pytest.mark.parametrize("text", ["0", "-1", "nan", "inf", "-inf", "big"])
def test_focal_must_be_finite_and_positive(text):
    with pytest.raises(Exception, match="focal length"):
        focal_pixels(text)


def test_fov_and_focal_accept_valid_values():
    assert fov_degrees("60") == 60.0 and fov_degrees("179.5") == 179.5
    assert focal_pixels("525.5") == 525.5 and focal_pixels("auto") == "auto"


# --- library --------------------------------------------------------------------------------


@pytest.fixture
def folder(tmp_path):
    for k in range(5):
        random_image(tmp_path / "in" / f"img_{k}.png", k, (40, 56) if k != 3 else (48, 36))
    return tmp_path


def test_decoding_is_lazy_one_batch_at_a_time(folder):
    planned = plan_outputs(find_inputs(str(folder / "in")), folder / "out", ["npy"])
    reads = []

    def read(path):
        reads.append(path)
        return read_image_rgb(path)

    batches = iter_batches(planned, 2, on_bad=lambda item, reason: None, read=read)
    seen = 0
    for batch in batches:
        seen += len(batch)
        # Read so far: this batch and the images before it, plus at most the one image that
        # ended it by having another size.
        assert seen <= len(reads) <= seen + 1
    assert seen == 5 and len(reads) == 5


def test_an_unreadable_image_is_reported_and_the_batch_goes_on(folder):
    (folder / "in" / "img_1.png").write_bytes(b"broken")
    planned = plan_outputs(find_inputs(str(folder / "in")), folder / "out", ["npy"])
    bad = []
    got = [item.key for batch in iter_batches(planned, 4, lambda i, r: bad.append(i.key))
           for item, _ in batch]  # fmt: skip
    assert bad == ["img_1.png"] and got == ["img_0.png", "img_2.png", "img_3.png", "img_4.png"]


def test_outputs_keep_the_extension_and_never_leave_out(tmp_path):
    for name in ["a.jpg", "a.png", "s.1.png", "s.2.png", "sub/a.png"]:
        random_image(tmp_path / "in" / name, 0)
    planned = plan_outputs(find_inputs(str(tmp_path / "in")), tmp_path / "out", ["npy", "vis"])
    stems = sorted(p.path("npy").relative_to(tmp_path / "out").as_posix() for p in planned)
    assert stems == ["a.jpg.npy", "a.png.npy", "s.1.png.npy", "s.2.png.npy", "sub/a.png.npy"]
    assert planned[0].path("vis").name == "a.jpg_vis.png"
    with pytest.raises(ValueError, match="is inside the input folder"):
        plan_outputs(find_inputs(str(tmp_path / "in")), tmp_path / "in" / "sub" / "pred", ["npy"])


def test_a_file_the_index_does_not_list_is_never_replaced(folder):
    out = folder / "out"
    planned = plan_outputs(find_inputs(str(folder / "in")), out, ["npy", "png16", "vis"])
    (out).mkdir()
    (out / "img_2.png.png").write_bytes(b"someone's picture")
    with pytest.raises(ValueError, match="img_2.png.png exists and .* does not list it"):
        PredictionIndex(out).check_free(planned, ["npy", "png16", "vis"])
    (out / INDEX_NAME).write_text("{not json")
    with pytest.raises(ValueError, match="cannot be read as JSON.*kept as it is"):
        PredictionIndex(out)


def test_a_full_disk_never_leaves_a_partial_file(folder, monkeypatch):
    model = build_model("tiny_lrn").eval()
    out = folder / "out"
    planned = plan_outputs(find_inputs(str(folder / "in")), out, ["npy", "png16", "vis"])
    settings = PredictSettings(short_side=32)
    index = PredictionIndex(out)
    index.start_run({"what": "first"})
    predict_files(model, planned, index, settings, progress=False)
    before = {p: p.read_bytes() for p in out.iterdir()}

    def disk_full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(np.lib.format, "write_array", disk_full)
    index = PredictionIndex(out)
    index.check_free(planned, settings.kinds)  # a rerun of the same images is allowed
    index.start_run({"what": "second"})
    with pytest.raises(OSError, match="No space left"):
        predict_files(model, planned, index, settings, progress=False)
    after = {p: p.read_bytes() for p in out.iterdir() if p.name != INDEX_NAME}
    assert after == {p: b for p, b in before.items() if p.name != INDEX_NAME}  # old or new only
    entry = json.loads((out / INDEX_NAME).read_text())["images"]["img_0.png"]
    assert entry["complete"] is False and entry["run"] == 1  # it says the run stopped there


def test_skipped_images_give_one_line_naming_them(folder):
    (folder / "in" / "img_4.png").write_bytes(b"")
    model = build_model("tiny_lrn").eval()
    planned = plan_outputs(find_inputs(str(folder / "in")), folder / "out", ["npy"])
    index = PredictionIndex(folder / "out")
    index.start_run({})
    report = predict_files(model, planned, index, PredictSettings(short_side=32), progress=False)
    assert len(report.written) == 4 and len(report.skipped) == 1
    with pytest.raises(BadSamplesError, match=r"1 of 5 images were skipped: .*img_4\.png"):
        report.raise_if_skipped()


def test_the_checkpoint_s_training_resolution_is_the_default(tmp_path):
    model = build_model("tiny_lrn").eval()
    path = save_model(tmp_path / "m.pt", model, input_size=TRAINED)
    loaded = load_model(path)
    assert loaded.input_size == InputSize((32, 32), 32)
    assert choose_short_side(loaded, None)[0] == 32 and choose_short_side(loaded, 64)[0] == 64
    resaved = load_model(save_model(tmp_path / "again.pt", loaded))  # save_model keeps it
    assert resaved.input_size == loaded.input_size
    plain = load_model(save_model(tmp_path / "plain.pt", model))
    assert plain.input_size is None and choose_short_side(plain, None)[0] == DEFAULT_SHORT_SIDE
    assert InputSize.from_dict({"crop_size": [48, 64]}).inference_short_side == 48
    assert InputSize.from_dict({"crop_size": "big", "short_side": -1}) is None


def test_the_picture_shows_the_image_beside_the_depth_and_its_colour_bar():
    rng = np.random.default_rng(0)
    image = rng.random((40, 56, 3)).astype(np.float32)
    depth = np.exp(rng.normal(size=(40, 56)))
    picture = prediction_picture(image, depth, 0.5, 3.0, "depth (up to scale)")
    assert picture.shape[0] == 256  # small images are enlarged to stay legible
    scale = 256 / 40
    left = cv2.resize(image, (round(56 * scale), 256), interpolation=cv2.INTER_NEAREST)
    expected = (255 * left + 0.5).astype(np.uint8)[:, :, ::-1]
    np.testing.assert_array_equal(picture[:, : expected.shape[1]], expected)
    assert (
        prediction_picture(image.repeat(40, 0), depth.repeat(40, 0), 0.5, 3.0, "d").shape[0] == 1024
    )


def test_the_colour_bar_uses_the_depth_colour_scale():
    from gp2.evaluation import report

    bar = depth_colorbar(300, 0.5, 4.0, "depth (up to scale)")
    rows = 300 - 2 * report.COLORBAR_PAD
    column = bar[report.COLORBAR_PAD : report.COLORBAR_PAD + rows, 4 + report.COLORBAR_WIDTH // 2]
    # Row r shows the depth whose inverse sits (1 - r / (rows - 1)) of the way from far to near.
    nearness = 1.0 - np.arange(rows) / (rows - 1)
    depth = 1.0 / (1.0 / 4.0 + nearness * (1.0 / 0.5 - 1.0 / 4.0))
    np.testing.assert_array_equal(column, colorize_depth(depth[:, None], vmin=0.5, vmax=4.0)[:, 0])
    assert depth[0] == pytest.approx(0.5) and depth[-1] == pytest.approx(4.0)  # near on top
