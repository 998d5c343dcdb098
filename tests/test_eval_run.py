"""What an evaluation run says it scored: partial splits marked in summary.json, table.md and the
printed lines; the published row refused on them unless asked, and saved when shown; the
provenance of the numbers; a reused OUT folder refused; no scored sample an error; flags and roots
checked before anything runs. And its layering: one protocol lookup per dataset, and data never
importing evaluation."""

from __future__ import annotations

import datetime
import json
import re

import pytest
import torch
import yaml
from fixtures.eval_datasets import write_fixture

from gp2.errors import ConfigError
from gp2.evaluation import EvalRun, PredictionSource, eval_provenance, get_protocol, protocols
from gp2.evaluation.datasets import explicit_roots, resolve_eval_root
from gp2.evaluation.evaluator import run_on_dataset
from gp2.models import build_model, save_model
from gp2.models.io import load_eval_model
from gp2.provenance import sha256_file
from tests.test_eval_e2e import evaluate, run_script
from tests.test_import_rules import MODULES, imports_of, module_name, within
from tests.test_trainer import tiny_tree

SYNTHETIC = {"synthetic": {"num": 2, "size": (32, 48)}}
TUM_OFFICIAL = 1815  # data_manifests/official/tum_test.txt


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A tum fixture of 2 samples (a partial split) and a tiny_lrn checkpoint."""
    base = tmp_path_factory.mktemp("run")
    tum = write_fixture("tum", base / "tum", num=2)
    torch.manual_seed(0)
    checkpoint = save_model(base / "tiny.pt", build_model("tiny_lrn"))
    return {"base": base, "roots": {"tum": str(tum["root"])}, "checkpoint": checkpoint}


def _score(world, out, datasets=("tum", "synthetic"), roots=None, **options):
    options = {"checkpoint": world["checkpoint"], "short_side": 64} | options
    roots = world["roots"] if roots is None else roots
    return evaluate(out, datasets, roots, dataset_options=SYNTHETIC, **options)


def test_a_partial_split_is_marked_in_the_summary_the_table_and_the_lines(world, tmp_path, capsys):
    summary = _score(world, tmp_path)["datasets"]
    tum, synthetic = summary["tum"], summary["synthetic"]
    assert tum["num_official"] == TUM_OFFICIAL and "found 1 of 1815" in tum["partial"]
    assert synthetic["num_official"] == 2 and "partial" not in synthetic
    assert json.loads((tmp_path / "summary.json").read_text())["datasets"] == summary
    table = (tmp_path / "table.md").read_text().splitlines()
    assert re.search(r"\| \d\.\d{3}† \| \d\.\d{3} \|", table[2]), table[2]  # tum, synthetic
    assert table[4:] == ["† tum: partial split, 2 of 1815 official samples scored"]
    printed = capsys.readouterr().out
    assert "over 2 of 2 samples; partial split: 2 of 1815 official samples scored" in printed
    assert re.search(r"synthetic: .* over 2 of 2 samples\n", printed)


def test_max_samples_makes_a_complete_split_partial(world, tmp_path):
    summary = _score(world, tmp_path, ["synthetic"], max_samples=1)["datasets"]["synthetic"]
    assert summary["partial"] == "first 1 of 2 samples" and summary["num_samples"] == 1
    table = (tmp_path / "table.md").read_text()
    assert "† synthetic: partial split, 1 of 2 official samples scored" in table


def test_the_published_row_is_refused_on_a_partial_split_unless_asked_then_saved(world, tmp_path):
    reference = {"name": "b5_lrn", "reference": "official", "reference_model": "b5_lrn"}
    with pytest.raises(ValueError, match="tum would be scored on part .*--allow-partial-reference"):
        _score(world, tmp_path / "refused", **reference)
    assert not (tmp_path / "refused" / "tum.csv").exists()  # refused before any scoring
    summary = _score(world, tmp_path / "shown", allow_partial_reference=True, **reference)
    row = summary["reference"]["datasets"]["tum"]
    assert summary["reference"]["name"] == "official" and summary["reference"]["model"] == "b5_lrn"
    assert row["published"] == pytest.approx(0.1305) and row["metric"] == "delta1_err"
    assert row["gp2"] == summary["datasets"]["tum"]["scale"]["delta1_err"]
    assert row["diff"] == row["gp2"] - row["published"] and "found 1 of 1815" in row["partial"]
    assert set(summary["reference"]["datasets"]) == {"tum"}  # synthetic has no published value
    saved = json.loads((tmp_path / "shown" / "summary.json").read_text())
    assert saved["reference"] == summary["reference"]
    lines = (tmp_path / "shown" / "reference.md").read_text().splitlines()
    assert "README" in lines[0] and f"diff {row['diff']:+.4f}" in lines[1]
    assert lines[1].endswith("(partial split: 2 of 1815 official samples scored)")


def test_provenance_names_the_source_its_hash_the_short_side_and_the_code(world, tmp_path):
    model = load_eval_model(world["checkpoint"])
    source = PredictionSource(model, short_side=64)
    block = eval_provenance(source, checkpoint=world["checkpoint"])
    summary = _score(world, tmp_path, ["synthetic"], provenance=block)
    saved = json.loads((tmp_path / "summary.json").read_text())["provenance"]
    assert saved == summary["provenance"] == block
    assert saved["checkpoint"] == str(world["checkpoint"]) and saved["short_side"] == 64
    assert saved["checkpoint_sha256"] == sha256_file(world["checkpoint"])
    assert saved["commit"] and {"gp2", "torch", "timm", "numpy"} <= set(saved["versions"])
    assert datetime.datetime.fromisoformat(saved["date"]).tzinfo is not None
    files = eval_provenance(PredictionSource(directory=tmp_path / "pred", space="disparity"))
    assert files["predictions"] == str(tmp_path / "pred") and files["space"] == "disparity"
    assert files["short_side"] is None and "checkpoint" not in files


def test_a_reused_out_folder_is_refused_unless_overwrite_which_removes_only_gp2_files(
    world, tmp_path
):
    (tmp_path / "manifests" / "tum").mkdir(parents=True)  # scans only: not a run's results
    _score(world, tmp_path, ["synthetic"])
    (tmp_path / "notes.txt").write_text("mine")
    stale = r"\(summary\.json, table\.md, synthetic\.csv\)"
    with pytest.raises(ValueError, match=f"--out {tmp_path} holds .*{stale}: pass --overwrite"):
        _score(world, tmp_path, ["tum"])
    assert (tmp_path / "synthetic.csv").is_file()  # nothing removed without --overwrite
    _score(world, tmp_path, ["tum"], overwrite=True)
    kept = sorted(p.name for p in tmp_path.iterdir())
    assert kept == ["notes.txt", "summary.json", "table.md", "tum.csv"]
    assert list(json.loads((tmp_path / "summary.json").read_text())["datasets"]) == ["tum"]


def test_a_run_that_scores_no_sample_is_an_error(world, tmp_path):
    (tmp_path / "pred").mkdir()  # no prediction file: every sample is unreadable
    with pytest.raises(ValueError, match=r"tum: no sample scored \(0 of 2 read, 2 unreadable"):
        evaluate(tmp_path / "out", ["tum"], world["roots"], predictions=tmp_path / "pred",
                 space="depth", on_bad="skip")  # fmt: skip
    for options in ({"max_samples": 0}, {"max_samples": -3}, {"batch_size": 0}):
        with pytest.raises(ValueError, match=f"{next(iter(options))} must be >= 1"):
            EvalRun(("tum",), tmp_path, **options)
    with pytest.raises(ValueError, match="batch_size must be >= 1, got -5"):
        run_on_dataset([], lambda s: s, "depth", get_protocol("tum"), [], batch_size=-5)


@pytest.mark.parametrize(("flag", "value"), [("--max-samples", "0"), ("--batch-size", "-5")])
def test_flags_that_would_score_nothing_are_usage_errors_naming_the_flag(tmp_path, flag, value):
    done = run_script("eval", "--datasets", "synthetic", "--predictions", tmp_path, "--space",
                      "depth", "--out", tmp_path / "out", flag, value)  # fmt: skip
    assert done.returncode == 2 and not (tmp_path / "out").exists()
    assert f"argument {flag}: must be an integer >= 1, got '{value}'" in done.stderr


def test_help_shows_the_defaults():
    done = run_script("eval", "--help")
    assert done.returncode == 0
    text = " ".join(done.stdout.split())
    for default in ("shorter side (default: 384)", "samples per forward (default: 1)"):
        assert default in text


def test_a_root_that_is_not_a_folder_is_said_first_in_one_line(tmp_path):
    files = ["--predictions", tmp_path, "--space", "depth", "--out", tmp_path / "o"]
    done = run_script("eval", "--datasets", "nyu", "--root", "nyu=/does/not/exist", *files)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 7 and len(lines) == 1, done.stderr
    assert lines[0].startswith("error: root /does/not/exist of dataset 'nyu' is not a folder")


def test_roots_follow_the_config_rule_and_are_checked_before_anything_runs(
    world, tmp_path, monkeypatch
):
    nyu, synthetic = get_protocol("nyu"), get_protocol("synthetic")
    monkeypatch.delenv("GP2_DATA_ROOT", raising=False)
    assert resolve_eval_root(synthetic, {}) is None  # procedural: rendered
    with pytest.raises(ConfigError, match="'nyu' needs its folder: pass --root nyu=DIR"):
        resolve_eval_root(nyu, {})
    (tmp_path / "data" / "nyu").mkdir(parents=True)
    monkeypatch.setenv("GP2_DATA_ROOT", str(tmp_path / "data"))
    assert resolve_eval_root(nyu, {}) == str(tmp_path / "data" / "nyu")
    assert resolve_eval_root(synthetic, {}) is None  # no $GP2_DATA_ROOT/synthetic folder
    assert resolve_eval_root(nyu, {"nyu": str(tmp_path)}) == str(tmp_path)  # given: first
    config = tmp_path / "run.yaml"
    tree = tiny_tree(tmp_path / "r", 1, data={"roots": {"nyu": "/from/config", "tum": "/t"}})
    config.write_text(yaml.safe_dump(tree))
    roots = explicit_roots(["nyu=/from/flag"], config)
    assert roots["nyu"] == "/from/flag" and roots["tum"] == "/t"
    with pytest.raises(FileNotFoundError, match="^root /from/flag of dataset 'nyu' is not a"):
        _score(world, tmp_path / "out", ["synthetic", "nyu"], roots=roots)
    assert not (tmp_path / "out").exists()  # nothing written, nothing scored
    with pytest.raises(ValueError, match="--root takes NAME=DIR, got 'nyu'"):
        explicit_roots(["nyu"])


def test_a_run_looks_each_protocol_up_once(world, tmp_path, monkeypatch):
    lookups: list[str] = []
    real_get = protocols.PROTOCOLS.get

    def counted(name):
        lookups.append(name)
        return real_get(name)

    monkeypatch.setattr(protocols.PROTOCOLS, "get", counted)
    _score(world, tmp_path, reference="official", reference_model="b5_lrn",
           allow_partial_reference=True)  # fmt: skip
    assert lookups == ["tum", "synthetic"]


def test_data_never_imports_evaluation():
    data = [p for p in MODULES if within(module_name(p), ("gp2.data",))]
    assert len(data) > 20
    for path in data:
        bad = sorted(m for m in imports_of(path) if within(m, ("gp2.evaluation",)))
        assert not bad, f"{module_name(path)} imports {bad}"
