"""Where manifests are written and found (beside the data, or the cache), and official id lists."""

from __future__ import annotations

from pathlib import Path

import pytest

from gp2.data import build_dataset, manifest, manifest_cli
from gp2.data.manifest import (
    cached_manifest_dir,
    manifest_write_path,
    official_ids,
    read_manifest,
    resolve_manifest,
    write_manifest,
)
from gp2.data.shards import Shard
from gp2.registry import DATASETS
from tests.fixtures.eval_datasets import write_fixture
from tests.fixtures.train_datasets import write_megadepth

REPO = Path(__file__).resolve().parents[1]


def _make_manifest_module():
    return manifest_cli


@pytest.fixture(autouse=True)
def private_places(tmp_path, monkeypatch):
    """A private cache, no manifest override, no official lists: nothing outside tmp_path."""
    monkeypatch.setenv("GP2_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("GP2_MANIFEST_DIR", raising=False)
    monkeypatch.setattr(manifest, "OFFICIAL_LIST_DIR", tmp_path / "no_official_lists")


def test_make_manifest_writes_beside_the_data_and_build_finds_it(tmp_path):
    truth = write_fixture("tum", tmp_path / "tum")
    (truth["root"] / "data_manifests").rename(tmp_path / "fixture_manifests")  # only ours left
    path = _make_manifest_module().make_manifest("tum", truth["root"], "test")
    assert path == truth["root"] / ".gp2_manifests" / "tum" / "test.txt"
    assert read_manifest(path).header["root"] == str(truth["root"].resolve())
    assert resolve_manifest("tum", "test", truth["root"]) == path
    dataset = build_dataset("tum", truth["root"], "test")
    assert [dataset.sample_id(row) for row in dataset.rows] == truth["ids"]


def test_a_read_only_root_gets_its_manifest_in_the_cache_keyed_by_the_root(tmp_path, monkeypatch):
    roots = [tmp_path / "a" / "data", tmp_path / "b" / "data"]  # one name, two roots
    for root in roots:
        root.mkdir(parents=True)
    monkeypatch.setattr(manifest.os, "access", lambda path, mode: False)  # root ignores chmod
    paths = [manifest_write_path("tum", "test", root) for root in roots]
    assert paths[0] != paths[1]
    for root, path in zip(roots, paths):
        assert path == cached_manifest_dir(root) / "tum" / "test.txt"
        assert path.is_relative_to(tmp_path / "cache" / "manifests")
        assert path.parent.parent.name.startswith("data-")
        write_manifest(path, "tum", "test", ("h5",), [{"h5": "x.h5"}], root=str(root))
        assert resolve_manifest("tum", "test", root) == path
    assert not (roots[0] / ".gp2_manifests").exists()


def test_lookup_order_and_the_message_when_nothing_is_found(tmp_path, monkeypatch):
    root = tmp_path / "root"
    own = write_manifest(root / "data_manifests/x/train.txt", "x", "train", ("a",), [])
    beside = write_manifest(root / ".gp2_manifests/x/train.txt", "x", "train", ("a",), [])
    assert resolve_manifest("x", "train", root) == own
    own.unlink()
    assert resolve_manifest("x", "train", root) == beside
    override = write_manifest(tmp_path / "env/x/train.txt", "x", "train", ("a",), [])
    monkeypatch.setenv("GP2_MANIFEST_DIR", str(tmp_path / "env"))
    assert resolve_manifest("x", "train", root) == override
    with pytest.raises(FileNotFoundError, match="make_manifest.py y --root"):
        resolve_manifest("y", "train", root)
    assert all(REPO not in p.parents for p in manifest.manifest_candidates("x", "train", root))


def test_official_ids_skip_comments_and_blank_lines(tmp_path):
    (tmp_path / "nyu_test.txt").write_text("# official NYUv2 test ids\n0001\n\n0002\n# end\n")
    assert official_ids("nyu", "test", tmp_path) == ["0001", "0002"]
    assert official_ids("nyu", "train", tmp_path) is None


def test_completeness_counts_against_the_official_list(tmp_path, monkeypatch):
    truth = write_fixture("tum", tmp_path / "tum")
    adapter = DATASETS.get("tum")
    lists = tmp_path / "official"
    lists.mkdir()
    (lists / "tum_test.txt").write_text("# ids\n" + "\n".join(truth["ids"]) + "\n")
    report = adapter.missing_report(truth["root"], "test", official_dir=lists)
    assert report.complete and str(report).endswith("found 3 of 3 samples")
    (lists / "tum_test.txt").write_text("\n".join([*truth["ids"][:2], "ghost_0001"]) + "\n")
    report = adapter.missing_report(truth["root"], "test", official_dir=lists)
    assert (report.found, report.expected) == (2, 3) and not report.complete
    assert report.missing == ("sample ghost_0001 (in the official list)",)
    assert "found 2 of 3 samples; missing: sample ghost_0001" in str(report)
    monkeypatch.setattr(manifest, "OFFICIAL_LIST_DIR", lists)  # the default folder
    assert adapter.missing_report(truth["root"], "test").expected == 3
    without = adapter.missing_report(truth["root"], "test", official_dir=tmp_path / "none")
    assert without.expected == adapter.expected_counts["test"] == 1815 and not without.complete


@pytest.mark.parametrize("name", ["tum", "megadepth"])  # a listing scan, a per-item scan
def test_sharded_scans_merge_to_the_one_run_manifest_byte_for_byte(tmp_path, name):
    if name == "tum":
        root, split = write_fixture("tum", tmp_path / name, num=5)["root"], "test"
    else:  # five pairs and an ordinal map, which the scan drops
        root, split = write_megadepth(tmp_path / name, num=5)["root"], "train"
    make_manifest = _make_manifest_module().make_manifest
    single = make_manifest(name, root, split, tmp_path / "one").read_bytes()
    for index in (2, 0, 1):
        make_manifest(name, root, split, tmp_path / "three", shard=Shard(index, 3), workers=2)
    assert make_manifest(name, root, split, tmp_path / "three", merge=True).read_bytes() == single
    adapter = DATASETS.get(name)
    rows = adapter.scan(root, split)  # the scan as make_manifest wrote it before sharding
    plain = write_manifest(tmp_path / "plain.txt", name, split, adapter.columns, rows,
                           root=str(root.resolve()))  # fmt: skip
    assert plain.read_bytes() == single and len(rows) == 5
