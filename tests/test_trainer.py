"""The training loop on CPU: exact resume, non-finite skips, bad input, run dir, SIGTERM."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml

from gp2.config import from_dict, load_config
from gp2.engine.distributed import per_rank_batch_size
from gp2.engine.trainer import Trainer
from gp2.errors import ConfigError, TrainingError
from gp2.models import load_model

REPO = Path(__file__).resolve().parents[1]
SIZE = [64, 64]


def tiny_tree(run_dir: Path, max_steps: int, **sections) -> dict:
    """A tiny_lrn run on procedural synthetic scenes, ~20 % UTS."""
    tree = {
        "data": {
            "train": [
                {"name": "synthetic", "options": {"num": 32, "size": SIZE, "uts_ratio": 0.2}}
            ],
            "roots": {"synthetic": None},
            "crop_size": SIZE,
        },
        "model": {"name": "tiny_lrn"},
        "train": {
            "max_steps": max_steps,
            "run_dir": str(run_dir),
            "batch_size": 4,
            "device": "cpu",
            "log_every": 1,
            "image_every": 0,
            "save_every": 0,
            "progress": False,
        },
    }
    for section, values in sections.items():
        tree.setdefault(section, {}).update(values)
    return tree


class RecordingTrainer(Trainer):
    """Records each step's total loss (None for a skipped step), read on the host each step."""

    def train_step(self, batch):
        result = super().train_step(batch)
        skipped = bool(result["nonfinite"])
        self.losses.append(None if skipped else float(result["scalars"]["loss/total"]))
        return result


def fit(tree: dict) -> RecordingTrainer:
    trainer = RecordingTrainer(from_dict(tree))
    trainer.losses = []
    trainer.fit()
    return trainer


def test_resume_is_exact(tmp_path):
    # 7 steps cross Lookahead's k=6 sync after the resume, so its slow weights must resume too.
    straight = fit(tiny_tree(tmp_path / "straight", 7))
    first = fit(tiny_tree(tmp_path / "resumed", 3))
    # A longer run is an explicit change: resume_changes=allow extends it from last.pt.
    second = fit(tiny_tree(tmp_path / "resumed", 7, train={"resume_changes": "allow"}))
    assert first.losses + second.losses == straight.losses
    expected = straight.model.state_dict()
    for key, value in second.model.state_dict().items():
        assert torch.equal(value, expected[key]), key
    loaded = load_model(tmp_path / "resumed" / "last.pt")
    for key, value in loaded.state_dict().items():
        assert torch.equal(value, expected[key]), key
    assert len(set(straight.losses)) == len(straight.losses)  # the batches really differ


def test_nonfinite_steps_are_skipped_and_counted(tmp_path):
    trainer = RecordingTrainer(from_dict(tiny_tree(tmp_path, 5)))
    trainer.losses = []
    loss_fn, calls = trainer.loss_fn, []

    def sometimes_nan(log_depth, target, mask, is_uts, image=None):
        calls.append(1)
        per_image, terms = loss_fn(log_depth, target, mask, is_uts, image=image)
        return (per_image * math.nan if len(calls) in (2, 3) else per_image), terms

    trainer.loss_fn = sometimes_nan
    weights = []
    original_step = trainer.train_step

    def step_and_snapshot(batch):
        result = original_step(batch)
        weights.append([p.detach().clone() for p in trainer.model.parameters()])
        return result

    trainer.train_step = step_and_snapshot
    summary = trainer.fit()
    assert summary["num_nonfinite"] == 2 and summary["step"] == 5
    assert trainer.losses[1] is None and trainer.losses[2] is None
    assert all(torch.equal(a, b) for a, b in zip(weights[0], weights[2]))  # skipped: no update
    assert not all(torch.equal(a, b) for a, b in zip(weights[2], weights[3]))


def test_consecutive_nonfinite_steps_abort(tmp_path):
    trainer = Trainer(from_dict(tiny_tree(tmp_path, 10, train={"max_consecutive_nonfinite": 3})))
    loss_fn = trainer.loss_fn
    trainer.loss_fn = lambda *args, **kwargs: (loss_fn(*args, **kwargs)[0] * math.inf, {})
    with pytest.raises(TrainingError, match="3 consecutive steps with a non-finite loss"):
        trainer.fit()


def test_skipped_share_above_limit_aborts_naming_the_dataset(tmp_path):
    trainer = Trainer(from_dict(tiny_tree(tmp_path, 1, data={"max_skip_fraction": 0.1})))
    healthy = {"dataset": ["synthetic"] * 4, "num_skipped_per_sample": [0] * 4}
    for _ in range(20):
        trainer._account(healthy, None)
    assert trainer.state.num_read == {"synthetic": 80}
    with pytest.raises(TrainingError, match="dataset 'synthetic'.*max_skip_fraction=0.1"):
        for _ in range(20):
            trainer._account(
                {"dataset": ["synthetic"] * 4, "num_skipped_per_sample": [0, 2, 0, 0]}, None
            )


def test_skips_are_counted_under_the_dataset_of_the_sample_that_replaced_them(tmp_path):
    trainer = Trainer(from_dict(tiny_tree(tmp_path, 1)))
    batch = {"dataset": ["a", "b", "a"], "num_skipped_per_sample": [0, 3, 1]}
    trainer._account(batch, None)
    # each sample is one successful read plus the unreadable files it stood in for
    assert trainer.state.num_read == {"a": 3, "b": 4}
    assert trainer.state.num_skipped == {"a": 1, "b": 3}


def test_checkpoint_of_another_model_is_refused(tmp_path):
    fit(tiny_tree(tmp_path, 1))
    other = tiny_tree(tmp_path, 2, model={"options": {"num_stages": 3}})
    with pytest.raises(ConfigError, match="holds model") as err:
        Trainer(from_dict(other))
    assert "\n" not in str(err.value) and "train.run_dir" in str(err.value)


def test_batch_size_must_divide_by_world_size():
    assert per_rank_batch_size(24, 4) == 6
    with pytest.raises(ConfigError, match="train.batch_size=6 .* world size 4"):
        per_rank_batch_size(6, 4)


@pytest.mark.parametrize("precision", ["bf16", "fp16"])
def test_mixed_precision_steps(tmp_path, precision):
    trainer = fit(tiny_tree(tmp_path, 2, train={"precision": precision}))
    assert all(loss is not None and math.isfinite(loss) for loss in trainer.losses)
    state = torch.load(tmp_path / "last.pt", weights_only=True)
    assert bool(state["scaler"]) == (precision == "fp16")


def test_run_dir_holds_config_checkpoints_events_and_best(tmp_path):
    evaluation = {
        "every": 2,
        "short_side": 64,
        "sets": [
            {
                "name": "synthetic",
                "split": "test",
                "protocol": "synthetic",
                "options": {"num": 2, "size": SIZE},
            }
        ],
    }
    tree = tiny_tree(tmp_path, 4, eval=evaluation, train={"image_every": 2, "save_every": 2})
    trainer = Trainer(from_dict(tree))
    summary = trainer.fit()
    assert load_config(tmp_path / "config.yaml") == from_dict(tree)
    names = {p.name for p in tmp_path.iterdir()}
    assert {"config.yaml", "last.pt", "best.pt", "step_00000002.pt"} <= names
    assert any(name.startswith("events.out.tfevents") for name in names)
    metrics = summary["metrics"]["synthetic_test"]
    assert 0.0 <= metrics["scale"]["delta1_err"] <= 1.0 and metrics["scale"]["rel"] > 0
    assert load_model(tmp_path / "best.pt").config == trainer.model.config


def start_long_training(run_dir: Path, config: Path) -> subprocess.Popen:
    """``scripts/train.py`` on a tiny 100 000-step run in a subprocess, returned once it has
    written its config (so it holds the run directory and trains)."""
    config.write_text(yaml.safe_dump(tiny_tree(run_dir, 100_000)))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    command = [sys.executable, str(REPO / "scripts" / "train.py"), "--config", str(config)]
    process = subprocess.Popen(command, cwd=REPO, env=env, stdout=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not (run_dir / "config.yaml").exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    return process


def test_sigterm_saves_a_loadable_checkpoint_and_resume_continues(tmp_path):
    run_dir = tmp_path / "run"
    process = start_long_training(run_dir, tmp_path / "kill.yaml")
    time.sleep(1.0)
    process.send_signal(signal.SIGTERM)
    stdout, _ = process.communicate(timeout=60)
    assert process.returncode == 128 + signal.SIGTERM and "SIGTERM" in stdout  # 143
    state = torch.load(run_dir / "last.pt", weights_only=True)
    step = state["trainer"]["step"]
    assert 1 <= step < 100_000
    assert load_model(run_dir / "last.pt").config["name"] == "tiny_lrn"
    resumed = tiny_tree(run_dir, step + 2, train={"resume_changes": "allow"})
    assert Trainer(from_dict(resumed)).fit()["step"] == step + 2
    assert torch.load(run_dir / "last.pt", weights_only=True)["trainer"]["step"] == step + 2


@pytest.mark.parametrize("channels_last", [True, False])
def test_the_config_sets_the_training_layout(tmp_path, channels_last):
    tree = tiny_tree(tmp_path, 1, model={"channels_last": channels_last})
    trainer = Trainer(from_dict(tree))
    assert trainer.model.channels_last is channels_last
    assert Trainer(from_dict(tiny_tree(tmp_path / "default", 1))).model.channels_last is True
