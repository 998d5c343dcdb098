"""Checkpoint files: atomic writes, keep-k, best, weights_only loading, RNG round trip."""

import random

import numpy as np
import pytest
import torch

from gp2.engine.checkpoint import (
    CheckpointManager,
    capture_rng_state,
    load_checkpoint,
    restore_rng_state,
    save_checkpoint,
)


def state(value: float) -> dict:
    return {"model_config": {"name": "x"}, "model": {"w": torch.full((2,), value)}, "step": 1}


def test_save_is_atomic_when_writing_fails(tmp_path, monkeypatch):
    path = tmp_path / "last.pt"
    save_checkpoint(path, state(1.0))

    def broken_save(obj, f):
        f.write(b"half a file")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(OSError):
        save_checkpoint(path, state(2.0))
    assert float(load_checkpoint(path)["model"]["w"][0]) == 1.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last.pt"]


def test_keep_last_k_and_best(tmp_path):
    manager = CheckpointManager(tmp_path, keep_last=2)
    for step in range(1, 5):
        manager.save(state(float(step)), step, periodic=True)
        if step == 2:
            manager.save_best()
    assert [p.name for p in manager.step_checkpoints()] == ["step_00000003.pt", "step_00000004.pt"]
    assert float(load_checkpoint(manager.last)["model"]["w"][0]) == 4.0
    assert float(load_checkpoint(manager.best)["model"]["w"][0]) == 2.0
    assert float(load_checkpoint(tmp_path / "step_00000003.pt")["model"]["w"][0]) == 3.0


def test_foreign_or_broken_files_give_one_line_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="junk.pt") as err:
        load_checkpoint(tmp_path / "junk.pt")
    assert "\n" not in str(err.value)
    torch.save({"weights": torch.zeros(1)}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a gp2 checkpoint"):
        load_checkpoint(tmp_path / "other.pt")


def test_objects_are_refused_by_weights_only(tmp_path):
    torch.save(
        {"model_config": {}, "model": {}, "bad": np.random.default_rng(0)}, tmp_path / "x.pt"
    )
    with pytest.raises(ValueError, match="x.pt"):
        load_checkpoint(tmp_path / "x.pt")


def test_rng_states_round_trip_through_a_file(tmp_path):
    torch.manual_seed(1), np.random.seed(2), random.seed(3)
    save_checkpoint(tmp_path / "c.pt", {**state(0.0), "rng": capture_rng_state()})
    expected = (torch.rand(4), np.random.rand(4), [random.random() for _ in range(4)])
    torch.manual_seed(9), np.random.seed(9), random.seed(9)
    restore_rng_state(load_checkpoint(tmp_path / "c.pt")["rng"])
    assert torch.equal(torch.rand(4), expected[0])
    assert np.array_equal(np.random.rand(4), expected[1])
    assert [random.random() for _ in range(4)] == expected[2]
