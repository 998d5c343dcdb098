"""A run directory holds one run's history: a new run never mixes with an old one's files,
retention and the fallback from a broken last.pt only use the run's own checkpoints, and
last.pt shares no storage with the step_*.pt it copies."""

from __future__ import annotations

import os
import shutil

import pytest
import torch

from gp2.config import from_dict
from gp2.engine.checkpoint import CheckpointManager
from gp2.engine.trainer import Trainer
from gp2.errors import ConfigError
from tests.test_faults_signals import small_tree


def _step(path) -> int:
    return torch.load(path, weights_only=True)["trainer"]["step"]


def _steps(run_dir) -> list[str]:
    return sorted(p.name for p in run_dir.glob("step_*.pt"))


def _run_files(run_dir) -> dict[str, bytes]:
    """The run's files and their bytes (the lock file belongs to whoever holds the folder)."""
    return {p.name: p.read_bytes() for p in run_dir.iterdir() if p.is_file() and p.name != ".lock"}


def test_resume_never_refuses_a_used_run_dir_and_archive_moves_the_old_run_away(tmp_path):
    periodic = {"save_every": 3, "keep_last": 2}
    Trainer(from_dict(small_tree(tmp_path, 9, train=periodic))).fit()
    old = _run_files(tmp_path)
    assert _steps(tmp_path) == ["step_00000003.pt", "step_00000006.pt"]
    with pytest.raises(ConfigError, match="already holds a run.*train.resume=archive") as err:
        Trainer(from_dict(small_tree(tmp_path, 4, train={**periodic, "resume": "never"})))
    assert "\n" not in str(err.value)
    assert _run_files(tmp_path) == old

    new = Trainer(from_dict(small_tree(tmp_path, 7, train={**periodic, "resume": "archive"})))
    assert new.state.step == 0
    new.fit()
    (archive,) = (tmp_path / "archive").iterdir()
    assert _run_files(archive) == old  # moved as they were
    # The new run's own step files are kept: the old run's step_6 is not in the way any more.
    assert _steps(tmp_path) == ["step_00000003.pt", "step_00000006.pt"]
    assert _step(tmp_path / "last.pt") == 7 and _step(tmp_path / "step_00000006.pt") == 6
    assert (tmp_path / ".lock").exists() and not (archive / ".lock").exists()


def test_retention_and_the_fallback_leave_another_runs_checkpoints_alone(tmp_path):
    other, mine = tmp_path / "other", tmp_path / "mine"
    Trainer(from_dict(small_tree(other, 12, train={"save_every": 10, "keep_last": 1}))).fit()
    periodic = {"save_every": 2, "keep_last": 2}
    Trainer(from_dict(small_tree(mine, 5, train=periodic))).fit()
    shutil.copy(other / "step_00000010.pt", mine)  # another run's file lands in the folder
    (mine / "last.pt").write_bytes(b"")  # and last.pt is lost
    extend = {**periodic, "resume_changes": "allow"}
    with pytest.warns(UserWarning, match="resuming from .*step_00000004.pt"):
        trainer = Trainer(from_dict(small_tree(mine, 7, train=extend)))
    assert trainer.state.step == 4  # this run's newest step, not the foreign step 10
    trainer.fit()
    assert _steps(mine) == ["step_00000004.pt", "step_00000006.pt", "step_00000010.pt"]
    assert _step(mine / "step_00000010.pt") == 10  # left as it was, neither used nor pruned


def test_last_pt_is_a_copy_so_damage_in_place_leaves_the_step_file_whole(tmp_path):
    manager = CheckpointManager(tmp_path, keep_last=1)  # the demo's keep_last
    state = {"model_config": {"name": "x"}, "model": {"w": torch.arange(50_000.0)}}
    manager.save(state, 4, periodic=True)  # a run killed right after this save
    last, step = manager.last, tmp_path / "step_00000004.pt"
    assert os.stat(last).st_ino != os.stat(step).st_ino and last.read_bytes() == step.read_bytes()
    with open(last, "r+b") as handle:  # damaged in place: a bad sector, a stray write
        handle.write(b"\xff" * 4096)
    with pytest.warns(UserWarning, match="resuming from .*step_00000004.pt"):
        loaded, path = manager.load_resumable()
    assert path == step and torch.equal(loaded["model"]["w"], state["model"]["w"])
