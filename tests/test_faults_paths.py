"""Path containment (gp2.paths): a manifest entry, an id or a symlink never reaches outside."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gp2.data import build_dataset
from gp2.errors import PathEscapeError
from gp2.evaluation.predictions import PredictionWriter, file_predictor, find_prediction_file
from gp2.paths import contained
from tests.fixtures import train_datasets as fx


def _rewrite_first_row(manifest, column_index: int, value: str) -> int:
    """Put ``value`` in the first sample line's column; returns that line's number."""
    lines = manifest.read_text().splitlines()
    line_no = next(i for i, line in enumerate(lines) if not line.startswith("#"))
    values = lines[line_no].split("\t")
    values[column_index] = value
    lines[line_no] = "\t".join(values)
    manifest.write_text("\n".join(lines) + "\n")
    return line_no + 1


@pytest.mark.parametrize("escape", ["../outside.png", "/proc/self/environ", "link_out.png"])
def test_manifest_entries_outside_the_root_are_refused_naming_the_line(tmp_path, escape):
    truth = fx.write_redweb(tmp_path / "rw", num=2)
    root = truth["root"]
    (tmp_path / "outside.png").write_bytes(b"secret")
    (root / "link_out.png").symlink_to(tmp_path / "outside.png")
    manifest = root / "data_manifests" / "redweb" / "train.txt"
    line_no = _rewrite_first_row(manifest, 0, escape)
    with pytest.raises(PathEscapeError, match=f"train.txt:{line_no}: sample 1") as err:
        build_dataset("redweb", root, "train")
    assert "secret" not in str(err.value)
    # without the up-front file check: names are still checked at load, symlinks at the read,
    # which refuses instead of skipping the row
    options = {"check_files": False, "on_error": "skip"}
    if escape != "link_out.png":
        with pytest.raises(PathEscapeError, match=f"train.txt:{line_no}"):
            build_dataset("redweb", root, "train", **options)
        return
    with pytest.raises(PathEscapeError, match="outside"):
        build_dataset("redweb", root, "train", **options)[0]


def test_contained_accepts_names_under_the_root(tmp_path):
    (tmp_path / "a").mkdir()
    assert contained(tmp_path, "a/b.png") == tmp_path / "a" / "b.png"
    for bad in ("", "a/../../x", "/etc/passwd", "a\\..\\x"):
        with pytest.raises(PathEscapeError):
            contained(tmp_path, bad)


@pytest.mark.parametrize("sample_id", ["/../../x", "../../x", "a/../../../x"])
def test_prediction_writer_refuses_ids_that_leave_the_folder(tmp_path, sample_id):
    writer = PredictionWriter(tmp_path / "out" / "pred", "nyu")
    with pytest.raises(PathEscapeError):
        writer.process({"id": sample_id}, torch.zeros(1, 1, 4, 4))
    assert not list(tmp_path.rglob("x.*")) and not list(tmp_path.parent.glob("x.*"))


def test_prediction_reads_refuse_ids_and_symlinks_that_leave_the_folder(tmp_path):
    folder = tmp_path / "pred" / "nyu"
    folder.mkdir(parents=True)
    np.save(tmp_path / "foreign.npy", np.ones((4, 4), np.float32))
    (folder / "inside.npy").symlink_to(tmp_path / "foreign.npy")
    np.save(folder / "fine.npy", np.ones((4, 4), np.float32))
    assert find_prediction_file(tmp_path / "pred", "nyu", "fine") == folder / "fine.npy"
    with pytest.raises(PathEscapeError, match="outside"):
        find_prediction_file(tmp_path / "pred", "nyu", "inside")
    with pytest.raises(PathEscapeError):
        find_prediction_file(tmp_path / "pred", "nyu", "../../foreign")
    with pytest.raises(PathEscapeError):
        file_predictor(tmp_path / "pred", "nyu")([{"id": "/../../foreign"}])
