"""The training loader: mixture draws -> worker processes -> fixed-size collated batches.

Exact resume despite prefetching: workers run ahead of the training loop, so the sampler's own
position says nothing about what the loop has used. :class:`TrainLoader` counts the batches
handed to the consumer; its state is the mixture position at that count, and loading it
rebuilds the batch stream from there (in-flight prefetched batches are dropped). Since each
draw carries its own augmentation seed, the batches do not depend on the number of workers.
"""

from __future__ import annotations

import functools
import random
from collections.abc import Iterator, Sequence
from typing import Any

import cv2
import numpy as np
import torch

from gp2.data.base import Transform
from gp2.data.batch_pool import BatchPool
from gp2.data.collate import collate
from gp2.data.mixture import Draw, MixtureDataset, MixtureSampler
from gp2.structures import Batch


class MixtureBatchSampler:
    """Infinite lists of ``batch_size`` draws of this rank, from local draw ``start``."""

    def __init__(self, sampler: MixtureSampler, batch_size: int) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.sampler = sampler
        self.batch_size = batch_size
        self.start = 0  # local draw of the next batch's first sample

    def __iter__(self) -> Iterator[list[Draw]]:
        position = self.start
        while True:
            yield self.sampler.local_draws(position, self.batch_size)
            position += self.batch_size


def seed_worker(worker_id: int, seed: int, rank: int) -> None:
    """Seed numpy, ``random`` and torch in a worker from ``(seed, rank, worker_id)``.

    The augmentation itself draws from per-sample seeds; this covers any library code that
    uses the global generators, so that it too differs across workers and repeats across runs.
    """
    state = np.random.SeedSequence([seed, rank, worker_id]).generate_state(2)
    np.random.seed(int(state[0]))
    random.seed(int(state[1]))
    torch.manual_seed(int(state[0]) << 32 | int(state[1]))


def init_worker(worker_id: int, seed: int, rank: int, pool: BatchPool | None = None) -> None:
    """Worker start-up: seeds (:func:`seed_worker`), one OpenCV thread per worker, so that
    many workers do not oversubscribe the cores (torch already uses one thread in workers), and
    the worker's side of the batch ``pool``."""
    seed_worker(worker_id, seed, rank)
    cv2.setNumThreads(1)
    if pool is not None:
        pool.start_worker(worker_id)


class TrainLoader:
    """Infinite iterable of collated batches with an exact ``state_dict`` (see module doc)."""

    def __init__(
        self,
        dataset: MixtureDataset,
        sampler: MixtureSampler,
        batch_size: int,
        pool: BatchPool | None = None,
        **dataloader_options: Any,
    ) -> None:
        self.dataset = dataset
        self.sampler = sampler
        self.pool = pool  # the workers' reused shared-memory batches (gp2.data.batch_pool)
        self.batch_sampler = MixtureBatchSampler(sampler, batch_size)
        self.dataloader = torch.utils.data.DataLoader(
            dataset, batch_sampler=self.batch_sampler, collate_fn=collate, **dataloader_options
        )
        self.num_batches = 0  # handed to the consumer since the sampler's origin
        self._iterator: Iterator[Batch] | None = None

    @property
    def batch_size(self) -> int:
        """Samples per batch (per rank)."""
        return self.batch_sampler.batch_size

    def __iter__(self) -> TrainLoader:
        return self

    def __next__(self) -> Batch:
        if self._iterator is None:
            self.batch_sampler.start = self.num_batches * self.batch_size
            self._iterator = iter(self.dataloader)
        batch = next(self._iterator)
        if self.pool is not None:
            batch = self.pool.materialize(batch)
        self.num_batches += 1
        self.sampler.num_draws = self.num_batches * self.batch_size
        return batch

    def state_dict(self) -> dict[str, Any]:
        """The mixture position after the batches the consumer has taken."""
        return {"sampler": self.sampler.state_dict(), "batch_size": self.batch_size}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue right after the recorded batches (batch size and world size may change)."""
        self.sampler.load_state_dict(state["sampler"])
        self.num_batches = 0
        self._iterator = None  # the next batch rebuilds the stream; prefetched ones are dropped


def build_train_loader(
    datasets: Sequence[Any],
    *,
    batch_size: int,
    weights: Sequence[float] | None = None,
    transform: Transform | None = None,
    num_workers: int = 0,
    seed: int = 0,
    rank: int = 0,
    world_size: int = 1,
    pin_memory: bool | None = None,
    persistent_workers: bool = True,
    prefetch_factor: int = 2,
    reuse_shared_memory: bool = True,
) -> TrainLoader:
    """Infinite training batches from an equal-probability (or ``weights``) dataset mixture.

    Args:
        datasets: map-style datasets with ``get(index, rng)`` and ``__len__`` (DepthDataset).
        batch_size: samples per batch on this rank.
        weights: relative dataset probabilities (default: equal).
        transform: ``transform(sample, rng)`` run in the workers, e.g.
            ``build_train_transform()``; every batch must come out one size.
        num_workers: loader processes (0: load in the calling process).
        seed: seed of the mixture stream, the augmentation seeds and the worker seeds.
        rank, world_size: DDP shard of the stream.
        pin_memory: page-locked batches for fast host-to-GPU copies (default: if CUDA exists).
        persistent_workers: keep workers alive across iterator rebuilds (resume).
        prefetch_factor: batches each worker loads ahead.
        reuse_shared_memory: workers write batches into shared memory they reuse once the
            consumer has dropped a batch (``gp2.data.batch_pool``; needs forked workers), else
            into fresh shared memory per batch, torch's default. Same values either way.
    """
    mixture = MixtureDataset(datasets, transform)
    sampler = MixtureSampler(mixture.sizes, weights, seed, rank, world_size)
    options: dict[str, Any] = {
        "num_workers": num_workers,
        "pin_memory": torch.cuda.is_available() if pin_memory is None else pin_memory,
        # A private generator: building iterators must not consume the global torch RNG.
        "generator": torch.Generator().manual_seed(
            int(np.random.SeedSequence([seed, rank]).generate_state(1)[0])
        ),
    }
    pool = None
    if num_workers > 0:
        if reuse_shared_memory and BatchPool.enabled():
            # A worker's slots: its prefetched batches, the consumer's batch and the next one.
            pool = BatchPool(num_workers, capacity=prefetch_factor + 2)
        # Workers are forked from this process: a fork taken while cv2's thread pool has idle
        # threads leaves the child's cv2.setNumThreads waiting forever on threads it does not
        # have. A one-thread pool in the parent has none (the workers do the image work anyway).
        cv2.setNumThreads(1)
        options.update(
            worker_init_fn=functools.partial(init_worker, seed=seed, rank=rank, pool=pool),
            persistent_workers=persistent_workers,
            prefetch_factor=prefetch_factor,
        )
    return TrainLoader(mixture, sampler, batch_size, pool, **options)
