"""Reused shared-memory batches (gp2.data.batch_pool): the same values as fresh shared memory,
a slot is reused only once every tensor and view of its batch is gone, and a kept batch or view
is never overwritten."""

from __future__ import annotations

import gc
import pickle
from multiprocessing.reduction import ForkingPickler

import pytest
import torch
from test_loader import assert_same_batches, loader, take
from test_loader_equivalence import transformed_batch
from torch.utils.data._utils.pin_memory import pin_memory

from gp2.data.batch_pool import BatchPool, FieldRef, acting_as_worker


def fields(seed: int) -> dict[str, list[torch.Tensor]]:
    g = torch.Generator().manual_seed(seed)
    return {
        "image": [torch.rand(3, 5, 7, generator=g) for _ in range(2)],
        "mask": [torch.rand(1, 5, 7, generator=g) > 0.5 for _ in range(2)],
        "is_uts": [torch.tensor(True), torch.tensor(False)],
    }


def send(refs: dict) -> dict:
    """What the main process receives: the worker's references pickled as a loader sends them."""
    return pickle.loads(ForkingPickler.dumps(refs))


@pytest.fixture
def pools():
    """A main-process pool and the worker pool of its worker 0, in this one process."""
    host = BatchPool(1, capacity=2)
    return host, host.worker(0)


def test_a_slot_is_reused_once_its_batch_is_gone(pools):
    host, worker = pools
    first = host.materialize(send(worker.stack(fields(0))))
    for key, values in fields(0).items():
        assert torch.equal(first[key], torch.stack(values)), key
    assert first["image"].dtype == torch.float32 and first["mask"].dtype == torch.bool
    second = host.materialize(send(worker.stack(fields(1))))
    assert worker.stack(fields(2)) is None  # both slots held: the caller stacks afresh
    del second
    gc.collect()
    third = host.materialize(send(worker.stack(fields(2))))
    assert len(worker.segments) == 2  # the second batch's slot, reused
    assert torch.equal(third["image"], torch.stack(fields(2)["image"]))
    assert torch.equal(first["image"], torch.stack(fields(0)["image"]))  # held, untouched


def test_a_kept_view_holds_its_slot(pools):
    host, worker = pools
    batch = host.materialize(send(worker.stack(fields(0))))
    view = batch["image"][1, 2]
    del batch
    gc.collect()
    host.materialize(send(worker.stack(fields(1))))  # dropped at once: its slot comes back
    gc.collect()
    for seed in (2, 3, 4):
        host.materialize(send(worker.stack(fields(seed))))
        gc.collect()
    assert len(worker.segments) == 2 and worker.stack(fields(5)) is not None
    assert torch.equal(view, fields(0)["image"][1][2])
    assert worker.free == set()  # the view's slot never came back


def test_an_unviewed_batch_releases_its_slot(pools):
    host, worker = pools
    for seed in range(4):  # each received, then dropped unviewed (a resume's prefetch)
        send(worker.stack(fields(seed)))
        gc.collect()
    assert len(worker.segments) == 1  # one slot, released every time


def test_pin_memory_copies_out_and_releases(pools, monkeypatch):
    host, worker = pools
    monkeypatch.setattr(torch.Tensor, "pin_memory", lambda self, *a, **k: self.clone())
    received = send(worker.stack(fields(0)))
    assert isinstance(received["image"], FieldRef)
    pinned = pin_memory(received)
    del received
    gc.collect()
    for key, values in fields(0).items():
        assert torch.equal(pinned[key], torch.stack(values)), key
    worker.stack(fields(1))
    worker.stack(fields(2))
    assert len(worker.segments) == 2  # the pinned copies hold no slot


def count_pooled(batches, monkeypatch) -> list[bool]:
    """Wraps ``BatchPool.materialize`` to record, per batch, whether it came in a slot."""
    seen, materialize = [], BatchPool.materialize

    def recording(batch):
        seen.append(isinstance(batch["image"], FieldRef))
        return materialize(batch)

    monkeypatch.setattr(batches.pool, "materialize", recording)
    return seen


def test_loader_batches_are_the_fresh_shared_memory_ones(monkeypatch):
    batches = loader(num_workers=2, prefetch_factor=2)
    assert batches.pool is not None and batches.pool.capacity == 4
    pooled = count_pooled(batches, monkeypatch)
    fresh = loader(num_workers=2, reuse_shared_memory=False)
    assert fresh.pool is None
    for expected in take(fresh, 7):  # each batch dropped before the next: slots recycle
        assert_same_batches([next(batches)], [expected])
    assert pooled == [True] * 7
    state = batches.state_dict()
    take(batches, 2)
    batches.load_state_dict(state)  # the prefetched batches are dropped unviewed
    for _ in range(12):
        next(batches)
    assert pooled[-12:] == [True] * 12  # their slots came back


def test_batches_kept_by_the_consumer_stay_intact(monkeypatch):
    batches = loader(num_workers=2, prefetch_factor=2)
    pooled = count_pooled(batches, monkeypatch)
    kept = take(batches, 12)
    assert_same_batches(kept, take(loader(), 12))
    assert 0 < pooled.count(True) <= 8  # 4 slots a worker, then fresh shared memory


def test_collate_in_a_pooled_worker_gives_the_private_batch(pools):
    host, worker = pools
    with acting_as_worker(worker):
        pooled = host.materialize(send(transformed_batch(True)))
    private = transformed_batch(False)
    assert list(pooled) == list(private)  # same keys, same order
    for key, value in private.items():
        if isinstance(value, torch.Tensor):
            assert pooled[key].dtype == value.dtype and pooled[key].shape == value.shape
            assert pooled[key].numpy().tobytes() == value.numpy().tobytes(), key
        else:
            assert pooled[key] == value, key
    assert transformed_batch(True)["image"].is_shared()  # outside the block: torch's path


def test_workers_not_forked_use_fresh_shared_memory(monkeypatch):
    monkeypatch.setattr("multiprocessing.get_start_method", lambda allow_none=False: "spawn")
    assert not BatchPool.enabled()
    assert loader(num_workers=2).pool is None  # the pipes would not reach spawned workers
    monkeypatch.setattr("multiprocessing.get_start_method", lambda allow_none=False: None)
    monkeypatch.setattr("multiprocessing.get_all_start_methods", lambda: ["fork", "spawn"])
    assert BatchPool.enabled()  # not set yet: the platform's default decides


def test_a_failed_stack_keeps_its_slot(pools):
    host, worker = pools
    bad = fields(0)
    bad["image"] = [bad["image"][0], bad["image"][1][:, :, :6]]  # sizes differ: stack refuses
    with pytest.raises(RuntimeError):
        worker.stack(bad)
    assert worker.free == {0}
    assert host.materialize(send(worker.stack(fields(1))))["image"].shape == (2, 3, 5, 7)


def test_full_shared_memory_stops_growing_the_pool(pools, monkeypatch):
    host, worker = pools
    kept = host.materialize(send(worker.stack(fields(0))))

    def full(self):
        raise RuntimeError("unable to allocate shared memory")

    monkeypatch.setattr(torch.Tensor, "share_memory_", full)
    assert worker.stack(fields(1)) is None  # the caller's fresh path reports it, if it fails
    assert worker.capacity == 1 and torch.equal(kept["image"], torch.stack(fields(0)["image"]))
