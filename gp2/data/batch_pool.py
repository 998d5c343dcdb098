"""Shared-memory batch buffers that loader workers reuse (docs/design.md §4, "Batch transport").

A torch loader worker normally stacks every batch into a fresh shared-memory segment: the kernel
reserves and zeroes its pages (``fallocate``) and faults each of them in as the stack writes it,
then the main process maps it anew and receives one file descriptor per tensor. For 384² crops
that costs more CPU than stacking itself, every batch. Here each worker keeps up to
``capacity`` segments and writes a batch into one the main process has released; only a small
reference travels with the batch (the segment's descriptor once, the first time a segment is
used), and the main process views the slot in place.

The release handshake: the main process turns a reference into tensors that share one buffer
object, and a ``weakref.finalize`` on that object, which runs when the last tensor or view of the
batch is gone, writes ``(token, slot)`` into the worker's release pipe. Before each batch the
worker reads its pipe and reuses a released segment; with none free and ``capacity`` reached it
falls back to a fresh segment (torch's usual path), so a consumer that keeps batches around is
only slower, never handed overwritten memory. A reference dropped without being viewed (the
prefetched batches a resume discards) releases its slot as it is collected. Through
``pin_memory`` (CUDA), each field is copied into pinned memory and the slot is released at once.

The pipes are inherited by forking: :meth:`BatchPool.enabled` is false under another start
method, and then workers use torch's path.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import secrets
import struct
import weakref
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

_MESSAGE = struct.Struct("<II")  # (worker pool token, slot); 8 bytes, atomic in a pipe
_ALIGN = 64
_HOSTS: weakref.WeakValueDictionary[int, BatchPool] = weakref.WeakValueDictionary()
_WORKER_POOL: WorkerPool | None = None  # set in a loader worker by ``BatchPool.start_worker``


@dataclass(frozen=True)
class Field:
    """Where one stacked tensor of a batch lies in its slot."""

    key: str
    dtype: str  # torch dtype name, e.g. "float32"
    shape: tuple[int, ...]
    offset: int  # bytes from the slot's start

    @property
    def numel(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64))

    @property
    def nbytes(self) -> int:
        return self.numel * getattr(torch, self.dtype).itemsize


def _layout(stacked: Mapping[str, list[torch.Tensor]]) -> tuple[tuple[Field, ...], int]:
    """The fields of a batch in one buffer, each aligned to 64 bytes, and its size in bytes."""
    fields, offset = [], 0
    for key, values in stacked.items():
        first = values[0]
        fields.append(Field(key, str(first.dtype).removeprefix("torch."),
                            (len(values), *first.shape), offset))  # fmt: skip
        offset += -(-fields[-1].nbytes // _ALIGN) * _ALIGN
    return tuple(fields), offset


class _ReleasePipe:
    """The main process's end of one worker's release pipe; closed when nothing can write to it
    any more (the pool and every outstanding claim), so a late release never hits a reused fd."""

    def __init__(self, fd: int) -> None:
        os.set_blocking(fd, False)
        self.fd = fd

    def send(self, token: int, slot: int) -> None:
        # Worker gone, or (never in practice) a full pipe: the slot just stays used.
        with contextlib.suppress(OSError):
            os.write(self.fd, _MESSAGE.pack(token, slot))

    def __del__(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self.fd)


class _Claim:
    """A slot held by the main process; releases it when collected."""

    def __init__(self, pipe: _ReleasePipe, token: int, slot: int) -> None:
        self.pipe, self.token, self.slot = pipe, token, slot

    def __del__(self) -> None:
        self.pipe.send(self.token, self.slot)


def _keep(claim: _Claim) -> None:
    """Finalizer target: holding ``claim`` in its arguments until the buffer dies is its job."""


class SlotRef:
    """A batch in a worker's slot, as the main process receives it (see the module doc)."""

    def __init__(self, segment: np.ndarray, fields: tuple[Field, ...], claim: _Claim) -> None:
        self.segment, self.fields, self.claim = segment, fields, claim

    def tensors(self) -> dict[str, torch.Tensor]:
        """The fields as tensors viewing the slot; the slot is released once all are gone."""
        owner = self.segment[:]  # one buffer object per call: its lifetime is the batch's
        weakref.finalize(owner, _keep, self.claim)
        return {
            f.key: torch.frombuffer(
                owner, dtype=getattr(torch, f.dtype), count=f.numel, offset=f.offset
            ).view(f.shape)  # fmt: skip
            for f in self.fields
        }


class FieldRef:
    """One field of a :class:`SlotRef`: what a pooled batch holds in place of a tensor until
    :meth:`BatchPool.materialize` (or ``pin_memory``, which copies it out) replaces it."""

    def __init__(self, slot: SlotRef, key: str) -> None:
        self.slot, self.key = slot, key

    def pin_memory(self, device: Any = None) -> torch.Tensor:
        return self.slot.tensors()[self.key].pin_memory()


def _receive(host_id: int, worker_id: int, token: int, slot: int, fields, segment) -> SlotRef:
    """Unpickling in the main process: register a segment sent for the first time, claim it."""
    host = _HOSTS.get(host_id)
    if host is None:
        raise RuntimeError("a pooled batch arrived after its loader was deleted")
    return host.receive(worker_id, token, slot, fields, segment)


class _SentSlot:
    """A slot as a worker sends it: pickles to a ``_receive`` call."""

    def __init__(self, pool: WorkerPool, slot: int, fields: tuple[Field, ...]) -> None:
        first_time = slot not in pool.sent
        pool.sent.add(slot)
        segment = pool.segments[slot] if first_time else None
        self.args = (pool.host_id, pool.worker_id, pool.token, slot, fields, segment)

    def __reduce__(self):
        return _receive, self.args


class WorkerPool:
    """A loader worker's segments: which are free, and writing a batch into one."""

    def __init__(self, host_id: int, worker_id: int, release_fd: int, capacity: int) -> None:
        os.set_blocking(release_fd, False)
        self.host_id, self.worker_id, self.release_fd = host_id, worker_id, release_fd
        self.capacity = capacity
        self.token = secrets.randbits(32)  # tells this worker's slots from a predecessor's
        self.segments: list[torch.Tensor] = []  # uint8, in shared memory
        self.free: set[int] = set()
        self.sent: set[int] = set()

    def _drain(self) -> None:
        while True:
            try:
                data = os.read(self.release_fd, 4096)  # a multiple of the 8-byte message
            except BlockingIOError:
                return
            if not data:
                return
            for token, slot in _MESSAGE.iter_unpack(data):
                if token == self.token:
                    self.free.add(slot)

    def _take(self, nbytes: int) -> int | None:
        self._drain()
        for slot in sorted(self.free):
            if self.segments[slot].numel() >= nbytes:
                self.free.discard(slot)
                return slot
        if len(self.segments) >= self.capacity:
            return None
        try:
            segment = torch.empty(nbytes, dtype=torch.uint8).share_memory_()
        except RuntimeError:  # shared memory full (e.g. a small /dev/shm): keep what we have
            self.capacity = len(self.segments)
            return None
        self.segments.append(segment)
        return len(self.segments) - 1

    def stack(self, stacked: Mapping[str, list[torch.Tensor]]) -> dict[str, Any] | None:
        """``{key: FieldRef}`` with each list stacked into a free slot; None when none is free
        (the caller then stacks into fresh shared memory)."""
        fields, nbytes = _layout(stacked)
        slot = self._take(nbytes)
        if slot is None:
            return None
        segment = self.segments[slot]
        try:
            for field in fields:
                out = segment[field.offset : field.offset + field.nbytes]
                out = out.view(getattr(torch, field.dtype))
                torch.stack(stacked[field.key], out=out.view(field.shape))
        except BaseException:
            self.free.add(slot)  # nothing was sent: the slot is still this worker's to use
            raise
        sent = _SentSlot(self, slot, fields)
        return {field.key: _PickledField(sent, field.key) for field in fields}


class _PickledField:
    """A field as a worker sends it; the slot's reference is pickled once (pickle's memo)."""

    def __init__(self, sent: _SentSlot, key: str) -> None:
        self.sent, self.key = sent, key

    def __reduce__(self):
        return FieldRef, (self.sent, self.key)


def worker_pool() -> WorkerPool | None:
    """This process's pool when it is a pooled loader worker, else None."""
    return _WORKER_POOL


@contextlib.contextmanager
def acting_as_worker(pool: WorkerPool) -> Iterator[WorkerPool]:
    """Collate into ``pool`` inside the block, as a loader worker does (benchmarks, tests)."""
    global _WORKER_POOL
    previous, _WORKER_POOL = _WORKER_POOL, pool
    try:
        yield pool
    finally:
        _WORKER_POOL = previous


class BatchPool:
    """The main process's side: one release pipe per worker, the segments workers have sent,
    and turning a received batch into tensors (:meth:`materialize`)."""

    def __init__(self, num_workers: int, capacity: int) -> None:
        self.capacity = capacity
        self.id = secrets.randbits(62)
        _HOSTS[self.id] = self
        pipes = [os.pipe() for _ in range(num_workers)]
        self._read_fds = [read for read, _ in pipes]
        self._pipes = [_ReleasePipe(write) for _, write in pipes]
        self._segments: dict[int, tuple[int, dict[int, np.ndarray]]] = {}
        weakref.finalize(self, _close_all, list(self._read_fds))

    @staticmethod
    def enabled() -> bool:
        """Whether loader workers will be forked, which the pipes need (asked without fixing
        the start method, which the user may still set)."""
        method = multiprocessing.get_start_method(allow_none=True)
        return (method or multiprocessing.get_all_start_methods()[0]) == "fork"

    def worker(self, worker_id: int) -> WorkerPool:
        """The pool of worker ``worker_id`` (its side of the release pipe)."""
        return WorkerPool(self.id, worker_id, self._read_fds[worker_id], self.capacity)

    def start_worker(self, worker_id: int) -> None:
        """In a freshly forked worker: make this process's pool (see :func:`worker_pool`)."""
        global _WORKER_POOL
        _WORKER_POOL = self.worker(worker_id)

    def receive(self, worker_id: int, token: int, slot: int, fields, segment) -> SlotRef:
        """A slot reference arriving from ``worker_id`` (see :func:`_receive`)."""
        known_token, segments = self._segments.get(worker_id, (None, {}))
        if known_token != token:  # a new worker process: its predecessor's slots are done
            segments = {}
            self._segments[worker_id] = (token, segments)
        if segment is not None:
            segments[slot] = segment.numpy()
        if slot not in segments:
            raise RuntimeError(f"pooled batch from worker {worker_id}: slot {slot} never sent")
        return SlotRef(segments[slot], fields, _Claim(self._pipes[worker_id], token, slot))

    @staticmethod
    def materialize(batch: dict[str, Any]) -> dict[str, Any]:
        """``batch`` with every :class:`FieldRef` replaced by its tensor (in place)."""
        refs = {key: value for key, value in batch.items() if isinstance(value, FieldRef)}
        views: dict[int, dict[str, torch.Tensor]] = {}
        for key, ref in refs.items():
            tensors = views.setdefault(id(ref.slot), ref.slot.tensors())
            batch[key] = tensors[ref.key]
        return batch


def _close_all(fds: list[int]) -> None:
    for fd in fds:
        with contextlib.suppress(OSError):
            os.close(fd)
