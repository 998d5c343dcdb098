"""Config values that parse but are wrong are refused in one line naming the key and its range;
a resume names every change (dataset sizes and seed included) and applies what it can."""

from __future__ import annotations

import math
import re

import pytest
import torch

from gp2.config import from_dict
from gp2.engine.trainer import Trainer
from gp2.errors import ConfigError
from gp2.models import save_model
from tests.test_faults_signals import small_tree

BAD_VALUES = [
    ("optim", "min_lr_ratio", -5.0, r"optim.min_lr_ratio must be finite and \[0, 1\]"),
    ("data", "hflip", 2.0, r"data.hflip must be finite and \[0, 1\]"),
    ("optim", "warmup_steps", -100, r"optim.warmup_steps must be >= 0"),
    ("optim", "grad_clip", -1.0, r"optim.grad_clip must be finite and >= 0"),
    ("optim", "grad_clip", math.nan, r"optim.grad_clip must be finite and >= 0, got nan"),
    ("optim", "weight_decay", math.nan, r"optim.weight_decay must be finite and >= 0"),
    ("optim", "warmup_start", math.nan, r"optim.warmup_start must be finite and \[0, 1\]"),
    ("optim", "momentum", 1.0, r"optim.momentum must be finite and \[0, 1\)"),
    ("optim", "decay", 0.0, r"optim.decay must be finite and \(0, 1\]"),
    ("optim", "lr", math.inf, r"optim.lr must be finite and > 0"),
    ("data", "max_skip_fraction", math.nan, r"data.max_skip_fraction must be finite"),
    ("data", "loader_timeout_s", -1.0, r"data.loader_timeout_s must be finite and >= 0"),
    ("train", "seed", -1, r"train.seed must be \[0, 9223372036854775808\)"),
    ("train", "save_every", -1, r"train.save_every must be >= 0"),
    ("train", "keep_last", -1, r"train.keep_last must be >= 0"),
    ("train", "max_consecutive_nonfinite", 0, r"train.max_consecutive_nonfinite must be >= 1"),
    ("loss", "min_valid", -1, r"loss.min_valid must be >= 0"),
    ("eval", "batch_size", 0, r"eval.batch_size must be >= 1"),
    ("eval", "short_side", 40, r"eval.short_side must be positive multiples of 32, got 40"),
    ("optim", "milestones", [10, 5], r"optim.milestones must increase strictly"),
]


@pytest.mark.parametrize(("section", "key", "value", "message"), BAD_VALUES)
def test_a_value_out_of_its_range_is_refused_naming_the_key_and_the_range(
    tmp_path, section, key, value, message
):
    tree = small_tree(tmp_path, 2, **{section: {key: value}})
    with pytest.raises(ConfigError, match=message) as err:
        from_dict(tree)
    assert "\n" not in str(err.value)
    assert not list(tmp_path.iterdir())


def _resume(tmp_path, **sections) -> Trainer:
    return Trainer(from_dict(small_tree(tmp_path, 4, **sections)))


@pytest.mark.parametrize(
    ("change", "named"),
    [
        ({"data": {"train": [{"name": "synthetic", "options": {"num": 40, "size": [32, 32]}}]}},
         r"data.train.0 \(synthetic\) number of samples: 32 -> 40"),
        ({"train": {"seed": 7}}, r"train.seed: 0 -> 7"),
    ],
)  # fmt: skip
def test_a_changed_mixture_is_named_on_resume_and_applied_with_allow(tmp_path, change, named):
    Trainer(from_dict(small_tree(tmp_path, 2))).fit()
    with pytest.raises(ConfigError, match=named) as err:
        _resume(tmp_path, **change)
    assert "train.max_steps: 2 -> 4" in str(err.value)  # every change, in one line
    allowed = {**change, "train": {**change.get("train", {}), "resume_changes": "allow"}}
    trainer = _resume(tmp_path, **allowed)
    sampler = trainer.loader.sampler
    assert trainer.state.step == 2 and sampler.origin == 2 * 4  # the stream goes on from there
    assert sampler.sizes == [len(trainer.loader.dataset.datasets[0])]
    assert trainer.fit()["step"] == 4


def test_another_optimizer_on_resume_starts_with_a_fresh_state(tmp_path, capsys):
    Trainer(from_dict(small_tree(tmp_path, 2, optim={"name": "adamw"}))).fit()
    allow = {"resume_changes": "allow"}
    trainer = _resume(tmp_path, optim={"name": "sgd"}, train=allow)
    assert "optimizer starts with a fresh state: optim.name changed" in capsys.readouterr().out
    assert type(trainer.optimizer).__name__ == "SGD" and trainer.fit()["step"] == 4
    # Weight decay switched on splits the parameter groups: the moments do not fit either.
    Trainer(from_dict(small_tree(tmp_path / "wd", 2))).fit()
    trainer = _resume(tmp_path / "wd", optim={"weight_decay": 1e-4}, train=allow)
    assert "its parameter groups changed" in capsys.readouterr().out
    assert trainer.fit()["step"] == 4


def test_resuming_a_weights_file_names_what_it_lacks(tmp_path):
    trainer = Trainer(from_dict(small_tree(tmp_path / "run", 1)))
    weights = save_model(tmp_path / "weights.pt", trainer.model)
    trainer.lock.release()
    tree = small_tree(tmp_path / "new", 2, train={"resume": str(weights)})
    with pytest.raises(ConfigError, match=r"weights.pt holds no optimizer, scheduler") as err:
        Trainer(from_dict(tree))
    assert re.search("not a training checkpoint", str(err.value)) and "\n" not in str(err.value)
    assert torch.load(weights, weights_only=True)["model_config"]["name"] == "tiny_lrn"
