"""What a training run leaves and says: its own NaN-free results file, a visible resume, a
finished run that changes nothing, and a config.yaml that names the data and the code."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import yaml

from gp2.config import from_dict, load_config, to_dict
from gp2.data.synthetic import make_synthetic
from gp2.engine.trainer import Trainer
from gp2.errors import ConfigError
from gp2.experiments.demo import load_experiment, run_experiment
from gp2.fileio import write_json
from gp2.provenance import package_versions
from tests.test_trainer import tiny_tree

REPO = Path(__file__).resolve().parents[1]
SCENES = {"num": 4, "size": [64, 64], "kinds": ["indoor"]}


def _with_eval(tree: dict, **options) -> dict:
    sets = [{"name": "synthetic", "split": "test", "protocol": "synthetic", "options": options}]
    return {**tree, "eval": {"sets": sets}}


def _strict_json(path: Path):
    return json.loads(path.read_text(), parse_constant=lambda name: pytest.fail(f"{name}: {path}"))


def test_write_json_writes_standard_json_with_null_where_a_value_is_not_finite(tmp_path):
    data = {"a": math.nan, "b": [1.0, math.inf, {"c": -math.inf}], "d": "x", "e": 2}
    assert _strict_json(write_json(tmp_path / "x.json", data)) == {
        "a": None,
        "b": [1.0, None, {"c": None}],
        "d": "x",
        "e": 2,
    }


def test_results_files_are_standard_json_with_null_for_metrics_that_do_not_apply(tmp_path):
    # Scenes without their plane ids have no right angles to score (as NYU has none).
    tree = _with_eval(tiny_tree(tmp_path / "run", 2), num=2, size=[64, 64], geometry=False)
    summary = Trainer(from_dict(tree)).fit()
    assert summary["metrics"]["synthetic_test"]["extra"]["scale_right_angle_err_deg"] is None
    recorded = _strict_json(tmp_path / "run" / "results.json")
    assert recorded["metrics"]["synthetic_test"]["extra"]["scale_right_angle_err_deg"] is None
    assert (
        recorded["metrics"]["synthetic_test"]["scale"]
        == summary["metrics"]["synthetic_test"]["scale"]
    )
    assert recorded["step"] == recorded["max_steps"] == 2 and recorded["seconds"] > 0
    # The demo's table reads a missing metric as NaN; its file holds null.
    cfg, demo = load_experiment(
        "demo_synthetic",
        [f"train.run_dir={tmp_path / 'demo'}", "train.max_steps=2", "train.progress=false",
         "data.train.0.options.num=8", "eval.sets.0.options.num=2",
         "eval.sets.0.options.geometry=false", "demo.parallel=false", "demo.test=null"],
    )  # fmt: skip
    run_experiment(cfg, demo)
    table = _strict_json(tmp_path / "demo" / "demo_results.json")
    assert table["runs"]["gp2"]["scale_right_angle_err_deg"] is None


def test_a_resume_says_from_which_step(tmp_path, capsys):
    Trainer(from_dict(tiny_tree(tmp_path, 2, train={"save_every": 1}))).fit()
    (tmp_path / "last.pt").replace(tmp_path / "keep.pt")
    longer = tiny_tree(tmp_path, 3, train={"resume": str(tmp_path / "keep.pt")})
    longer["train"]["resume_changes"] = "allow"
    capsys.readouterr()
    Trainer(from_dict(longer)).fit()
    out = capsys.readouterr().out
    assert f"resuming from step 2 of 3 ({tmp_path / 'keep.pt'})" in out
    assert "train.max_steps: 2 -> 3" in out


def test_a_longer_run_is_an_explicit_change(tmp_path):
    Trainer(from_dict(tiny_tree(tmp_path, 2))).fit()
    with pytest.raises(ConfigError, match=r"train.max_steps: 2 -> 4.*allow to extend the run"):
        Trainer(from_dict(tiny_tree(tmp_path, 4)))


@pytest.mark.parametrize("max_steps", [2, 1])
def test_a_finished_run_rerun_says_so_and_changes_nothing(tmp_path, capsys, max_steps):
    Trainer(from_dict(tiny_tree(tmp_path, 2))).fit()
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    capsys.readouterr()
    summary = Trainer(from_dict(tiny_tree(tmp_path, max_steps))).fit()
    assert "already finished (step 2" in capsys.readouterr().out
    after = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    assert after.keys() == before.keys()
    for name in before:  # the lock file aside, every byte as it was
        assert name == ".lock" or after[name] == before[name], name
    assert summary["step"] == 2 and summary["finished_before"]


def test_config_yaml_names_the_resolved_roots_the_code_and_the_package_versions(
    tmp_path, monkeypatch
):
    data_root = tmp_path / "data"
    make_synthetic(data_root / "synthetic", 8, (64, 64), 0, ("indoor",), "train")
    monkeypatch.setenv("GP2_DATA_ROOT", str(data_root))
    tree = tiny_tree(tmp_path / "run", 1)
    del tree["data"]["roots"]  # found through $GP2_DATA_ROOT only
    tree["data"]["train"][0]["options"] = {}
    Trainer(from_dict(tree)).fit()
    saved = tmp_path / "run" / "config.yaml"
    text = saved.read_text()
    assert yaml.safe_load(text)["data"]["roots"] == {"synthetic": str(data_root / "synthetic")}
    versions = package_versions()
    for name in ("gp2", "torch", "timm"):
        assert f"{name} {versions[name]}" in text
    assert "# git commit " in text and "# initial weights: random" in text
    monkeypatch.delenv("GP2_DATA_ROOT")
    reloaded = load_config(saved)  # enough to rerun: no environment needed
    assert reloaded.data.roots["synthetic"] == str(data_root / "synthetic")
    assert to_dict(reloaded)["model"] == tree["model"] | to_dict(reloaded)["model"]


def test_train_py_trains_a_plain_config_writes_results_and_prints_the_summary(tmp_path, commands):
    config = tmp_path / "plain.yaml"
    config.write_text(yaml.safe_dump(_with_eval(tiny_tree(tmp_path / "run", 2), **SCENES)))
    command = ["scripts/train.py", "--config", str(config)]
    first = commands.run(command, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    assert "finished at step 2 of 2" in first.stdout and "delta1_err" in first.stdout
    assert not (tmp_path / "run" / "demo_results.json").exists()
    again = commands.run(command, cwd=tmp_path)
    assert again.returncode == 0 and "already finished (step 2" in again.stdout
