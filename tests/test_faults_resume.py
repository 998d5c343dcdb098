"""Resume refuses a changed config (or applies it), falls back from a corrupt last.pt; the
eval config is checked before step 1 and the last steps are saved before the last validation."""

from __future__ import annotations

import pytest
import torch

from gp2.config import from_dict
from gp2.engine.trainer import Trainer
from gp2.errors import ConfigError
from tests.test_trainer import SIZE, tiny_tree

EVAL_SET = {"name": "synthetic", "split": "test", "protocol": "synthetic"}
EVAL_SET["options"] = {"num": 1, "size": SIZE}


def _lrs(trainer: Trainer) -> set[float]:
    return {group["lr"] for group in trainer.optimizer.param_groups}


def test_a_changed_lr_is_refused_then_applied_with_allow(tmp_path):
    Trainer(from_dict(tiny_tree(tmp_path, 2))).fit()
    changed = tiny_tree(tmp_path, 3, optim={"lr": 1e-4})
    with pytest.raises(ConfigError, match=r"optim.lr: 0.001 -> 0.0001.*resume_changes=allow"):
        Trainer(from_dict(changed))
    changed["train"]["resume_changes"] = "allow"
    trainer = Trainer(from_dict(changed))
    assert trainer.state.step == 2 and _lrs(trainer) == {1e-4}
    trainer.fit()
    assert _lrs(trainer) == {1e-4}
    assert torch.load(tmp_path / "last.pt", weights_only=True)["config"]["optim"]["lr"] == 1e-4


@pytest.mark.parametrize(
    ("section", "values", "message"),
    [
        ("eval", {"sets": [{**EVAL_SET, "protocol": "synthetc"}]}, "eval.sets.0.protocol"),
        ("eval", {"sets": [EVAL_SET], "best_metric": "scale/delta_err"}, "Did you mean"),
    ],
)
def test_a_bad_eval_config_fails_before_step_1(tmp_path, section, values, message):
    with pytest.raises(ConfigError, match=message):
        Trainer(from_dict(tiny_tree(tmp_path, 2, **{section: values})))
    assert not (tmp_path / "last.pt").exists()


def test_the_last_steps_are_saved_before_the_final_validation(tmp_path):
    trainer = Trainer(from_dict(tiny_tree(tmp_path, 2, eval={"sets": [EVAL_SET]})))

    def failing_validation():
        raise RuntimeError("validation crashed")

    trainer.validate = failing_validation
    with pytest.raises(RuntimeError, match="validation crashed"):
        trainer.fit()
    assert torch.load(tmp_path / "last.pt", weights_only=True)["trainer"]["step"] == 2


def test_a_corrupt_last_pt_resumes_from_the_newest_readable_step_checkpoint(tmp_path):
    Trainer(from_dict(tiny_tree(tmp_path, 5, train={"save_every": 2}))).fit()
    assert [p.name for p in sorted(tmp_path.glob("step_*.pt"))][-1] == "step_00000004.pt"
    last = tmp_path / "last.pt"
    last.write_bytes(last.read_bytes()[:1000])  # truncated as by a full disk
    with pytest.warns(UserWarning, match=r"last.pt cannot be read.*step_00000004.pt"):
        tree = tiny_tree(tmp_path, 6, train={"save_every": 2, "resume_changes": "allow"})
        trainer = Trainer(from_dict(tree))
    assert trainer.state.step == 4
    assert trainer.fit()["step"] == 6
