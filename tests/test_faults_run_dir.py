"""One run per run_dir (gp2.engine.runlock), copies of the file just written, SIGTERM, orphans."""

from __future__ import annotations

import os
import signal
import subprocess
import time

import pytest
import torch

from gp2.config import from_dict
from gp2.engine import checkpoint as checkpoint_module
from gp2.engine.checkpoint import CheckpointManager, save_checkpoint
from gp2.engine.runlock import RunLock
from gp2.engine.trainer import Trainer
from gp2.errors import RunLockedError
from tests.test_trainer import start_long_training, tiny_tree


def _state(step: int) -> dict:
    return {"model_config": {"name": "x"}, "model": {}, "step": torch.tensor(step)}


def _dead_pid() -> int:
    process = subprocess.Popen(["true"])
    process.wait()
    return process.pid


def test_concurrent_training_refuses_naming_the_holder_and_sigterm_exits_143(tmp_path):
    run_dir = tmp_path / "run"
    process = start_long_training(run_dir, tmp_path / "long.yaml")
    try:
        with pytest.raises(RunLockedError, match=f"PID {process.pid} .*train.py") as err:
            Trainer(from_dict(tiny_tree(run_dir, 3)))
        assert "\n" not in str(err.value)
        time.sleep(1.0)
        process.send_signal(signal.SIGTERM)
        stdout, _ = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 143 and "SIGTERM" in stdout
    assert torch.load(run_dir / "last.pt", weights_only=True)["trainer"]["step"] >= 1
    assert (run_dir / ".lock").read_text() == ""  # released: the next run starts silently
    Trainer(
        from_dict(tiny_tree(run_dir, 1_000_000, train={"resume_changes": "allow"}))
    ).lock.release()


def test_step_checkpoints_hold_their_own_step_when_last_pt_is_replaced_meanwhile(
    tmp_path, monkeypatch
):
    manager = CheckpointManager(tmp_path, keep_last=5)
    copy = checkpoint_module._copy

    def another_run_writes_first(src, dst):
        save_checkpoint(tmp_path / "last.pt", _state(999))  # the other run's save lands here
        copy(src, dst)

    monkeypatch.setattr(checkpoint_module, "_copy", another_run_writes_first)
    for step in (1, 2, 3):
        assert manager.save(_state(step), step, periodic=True) == manager.step_checkpoints()[-1]
    for step, path in zip((1, 2, 3), manager.step_checkpoints(), strict=True):
        assert int(torch.load(path, weights_only=True)["step"]) == step
    manager.save_best()
    assert int(torch.load(manager.best, weights_only=True)["step"]) == 3


def test_a_stale_lock_is_taken_over_with_a_warning(tmp_path):
    (tmp_path / ".lock").write_text(f"{_dead_pid()}\tpython scripts/train.py --config old\n")
    with pytest.warns(UserWarning, match="stale lock .*no longer running"):
        lock = RunLock(tmp_path).acquire()
    assert (tmp_path / ".lock").read_text().startswith(f"{os.getpid()}\t")
    lock.release()


def test_orphaned_temp_files_are_removed_at_start(tmp_path):
    orphan = tmp_path / f".last.pt.tmp{_dead_pid()}"
    orphan.write_bytes(b"")
    live = tmp_path / f".last.pt.tmp{os.getpid()}"  # a writer still running keeps its file
    live.write_bytes(b"")
    Trainer(from_dict(tiny_tree(tmp_path, 1))).lock.release()
    assert not orphan.exists() and live.exists()
