"""The training loader: mixture draws -> worker processes -> fixed-size collated batches.

Exact resume despite prefetching: workers run ahead of the training loop, so the sampler's own
position says nothing about what the loop has used. :class:`TrainLoader` counts the batches
handed to the consumer; its state is the mixture position at that count, and loading it
rebuilds the batch stream from there (in-flight prefetched batches are dropped). Since each
draw carries its own augmentation seed, the batches do not depend on the number of workers.

Signals and stalls: a SIGTERM or SIGINT sent to the whole process group (SLURM's scancel, a
preemption, systemd, Ctrl-C) is the training process's to act on, so the workers ignore both
and die with their parent instead (Linux's parent-death signal): a worker killed by it would
make torch raise "DataLoader worker ... Terminated" wherever the training process happens to
be. A batch from the workers that takes longer than ``timeout_s`` (a worker stopped, hung on a
file system) is a :class:`~gp2.errors.TrainingError` naming the worker and its state instead of a
wait forever; the deadline is an interval timer (SIGALRM) around the whole fetch, so it also
covers the receiving of the batch's shared memory from the worker, which torch's own
``timeout`` does not.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import os
import random
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from gp2.data.base import Transform
from gp2.data.batch_pool import BatchPool
from gp2.data.collate import collate
from gp2.data.mixture import Draw, MixtureDataset, MixtureSampler
from gp2.errors import TrainingError
from gp2.structures import Batch

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)
_PR_SET_PDEATHSIG = 1  # linux/prctl.h
# /proc/<pid>/stat states a stalled worker may be in, and what to do about each.
_STALL_HINTS = {
    "T": "it is stopped (SIGSTOP, Ctrl-Z): kill -CONT {pid} lets it go on",
    "t": "it is stopped by a debugger",
    "D": "it waits on the disk (a slow or hung file system holding the data)",
    "Z": "it has exited",
}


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


def init_worker(
    worker_id: int, seed: int, rank: int, pool: BatchPool | None = None, parent: int = 0
) -> None:
    """Worker start-up: signals left to the training process ``parent`` (the module doc),
    seeds (:func:`seed_worker`), one OpenCV thread per worker, so that many workers do not
    oversubscribe the cores (torch already uses one thread in workers), and the worker's side
    of the batch ``pool``."""
    leave_stop_signals_to(parent)
    seed_worker(worker_id, seed, rank)
    cv2.setNumThreads(1)
    if pool is not None:
        pool.start_worker(worker_id)


def leave_stop_signals_to(parent: int) -> None:
    """In a worker process: ignore SIGTERM and SIGINT (they were blocked since the fork, so
    none is lost in between) and die by SIGKILL when ``parent`` exits (Linux; elsewhere
    torch's own watchdog ends the worker a few seconds after its parent)."""
    for signum in STOP_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)
    signal.set_wakeup_fd(-1)  # the parent's wake-up pipe (if any) is not this process's
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL))
    if parent and os.getppid() != parent:  # it died before the prctl took effect
        os._exit(1)


@contextlib.contextmanager
def stop_signals_blocked() -> Iterator[None]:
    """SIGTERM and SIGINT held back in this thread inside the block, so that a process forked
    there starts with them blocked; one that arrived meanwhile is delivered on leaving."""
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


class _Stalled(Exception):
    """The deadline of a fetch passed."""


def _expire(signum: int, frame: Any) -> None:
    raise _Stalled


def _process_state(pid: int | None) -> str:
    """The one-letter state of ``pid`` in ``/proc`` ("?" where there is none)."""
    with contextlib.suppress(OSError, IndexError, TypeError):
        return Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0]
    return "?"


class TrainLoader:
    """Infinite iterable of collated batches with an exact ``state_dict`` (see module doc)."""

    def __init__(
        self,
        dataset: MixtureDataset,
        sampler: MixtureSampler,
        batch_size: int,
        pool: BatchPool | None = None,
        timeout_s: float = 0.0,
        **dataloader_options: Any,
    ) -> None:
        self.timeout_s = timeout_s if dataloader_options.get("num_workers") else 0.0
        self.dataset = dataset
        self.sampler = sampler
        self.pool = pool  # the workers' reused shared-memory batches (gp2.data.batch_pool)
        self.batch_sampler = MixtureBatchSampler(sampler, batch_size)
        self.dataloader = torch.utils.data.DataLoader(
            dataset, batch_sampler=self.batch_sampler, collate_fn=collate, **dataloader_options
        )
        self.num_batches = 0  # handed to the consumer since the sampler's origin
        self._iterator: Iterator[Batch] | None = None
        self._alarm: Any = None  # the SIGALRM handler the fetch deadline replaced, while armed

    @property
    def batch_size(self) -> int:
        """Samples per batch (per rank)."""
        return self.batch_sampler.batch_size

    def __iter__(self) -> TrainLoader:
        return self

    def __next__(self) -> Batch:
        if self._iterator is None:
            self.batch_sampler.start = self.num_batches * self.batch_size
            with stop_signals_blocked():  # the workers are forked here
                self._iterator = iter(self.dataloader)
        try:
            self._arm()
            batch = next(self._iterator)
        except _Stalled:
            raise TrainingError(self._stall_message()) from None
        finally:
            self.disarm()
        if self.pool is not None:
            batch = self.pool.materialize(batch)
        self.num_batches += 1
        self.sampler.num_draws = self.num_batches * self.batch_size
        return batch

    def _stall_message(self) -> str:
        """Which worker the batch waited for, its state and what to do."""
        iterator = self._iterator
        info = getattr(iterator, "_task_info", {}).get(getattr(iterator, "_rcvd_idx", -1))
        worker_id = info[0] if info else None
        workers = getattr(iterator, "_workers", [])
        pid = workers[worker_id].pid if worker_id is not None and worker_id < len(workers) else None
        state = _process_state(pid)
        hint = _STALL_HINTS.get(state, "it is busy or waiting (a sample this slow to read?)")
        return (
            f"data loader worker {worker_id} (pid {pid}, state {state}) sent no batch within "
            f"data.loader_timeout_s={self.timeout_s:g} s; {hint.format(pid=pid)}. Rerun the "
            f"same command to resume from the last checkpoint, or raise data.loader_timeout_s "
            f"(0 waits forever) for slow storage"
        )

    def _arm(self) -> None:
        """Start the fetch deadline: ``_Stalled`` once ``timeout_s`` have passed (in the main
        thread, where signals are handled; with workers only)."""
        if self.timeout_s > 0 and threading.current_thread() is threading.main_thread():
            self._alarm = signal.signal(signal.SIGALRM, _expire)
            signal.setitimer(signal.ITIMER_REAL, self.timeout_s)

    def disarm(self) -> None:
        """Cancel the fetch deadline, if armed. Idempotent: a consumer whose stop signal
        interrupted the fetch (and maybe this very call) calls it again."""
        if self._alarm is not None:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, self._alarm)
            self._alarm = None

    def close(self) -> None:
        """Stop the worker processes now (they also stop when the loader is collected); the
        next batch starts new ones."""
        self.disarm()
        iterator, self._iterator = self._iterator, None
        self.dataloader._iterator = None  # the persistent workers' iterator
        shutdown = getattr(iterator, "_shutdown_workers", None)
        if shutdown is not None:
            shutdown()

    def rewind(self, num_batches: int) -> None:
        """Count only the first ``num_batches`` batches as taken: one handed out while a stop
        interrupted the consumer was never used, and the next run must draw it again."""
        self.num_batches = num_batches
        self.sampler.num_draws = num_batches * self.batch_size

    def state_dict(self) -> dict[str, Any]:
        """The mixture position after the batches the consumer has taken."""
        return {"sampler": self.sampler.state_dict(), "batch_size": self.batch_size}

    def load_state_dict(self, state: dict[str, Any], same_stream: bool = True) -> None:
        """Continue right after the recorded batches (batch size and world size may change).
        ``same_stream=False`` takes only the recorded position, for a mixture whose seed or
        dataset sizes changed on purpose: the new stream goes on from there."""
        if same_stream:
            self.sampler.load_state_dict(state["sampler"])
        else:
            self.sampler.origin = int(state["sampler"]["num_global_draws"])
            self.sampler.num_draws = 0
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
    timeout_s: float = 0.0,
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
        timeout_s: with workers, a batch that takes longer is a ``TrainingError`` naming the
            worker (0: wait forever; see the module doc).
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
        init = functools.partial(init_worker, seed=seed, rank=rank, pool=pool, parent=os.getpid())
        options.update(
            worker_init_fn=init,
            persistent_workers=persistent_workers,
            prefetch_factor=prefetch_factor,
        )
    return TrainLoader(mixture, sampler, batch_size, pool, timeout_s, **options)
