"""Trainings side by side in worker processes that stop with their parent (docs/design.md §9).

The demo and the ablation train in a spawn pool (:func:`spawn_pool`). Three rules keep every
process accounted for, whatever signal arrives:

- SIGTERM/SIGINT to the parent (scancel, systemd, Ctrl-C) is forwarded to the workers inside
  ``with spawn_pool(...)``, and no task starts after it (those queued raise
  :class:`TaskStopped`); the parent keeps waiting, so each training saves its checkpoint and
  returns its summary (``interrupted``, ``signal``), and the parent reports every run's state.
  A task the signal reaches before its trainer took it over raises :class:`TaskStopped` too.
- A worker whose parent is gone (SIGKILL, an OOM kill, a closed terminal) sends itself SIGTERM,
  which the trainer turns into a checkpoint; it exits as soon as its task ends (nobody is left
  to take the result: waiting on the pool's pipes would hang it forever) or at once when idle.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import threading
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Any

from gp2.data.loader import stop_signals_blocked

PARENT_POLL_S = 1.0
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)

# Worker-side state (one task at a time per worker process).
_PARENT: int | None = None
_BUSY = False
_POOL_STOP: Any = None  # the parent's multiprocessing.Value: the stop signal it took, or 0


class TaskStopped(Exception):
    """A task stopped by ``signum`` before it started or before its trainer took the signal."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"stopped by {signal.Signals(signum).name} before training began")
        self.signum = signum

    def __reduce__(self):
        return TaskStopped, (self.signum,)


class _Interrupt(BaseException):
    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _interrupt_task(signum: int, frame: Any) -> None:
    raise _Interrupt(signum)


def _set_handlers(handler: Any) -> None:
    for signum in STOP_SIGNALS:
        signal.signal(signum, handler)


def _parent_gone() -> bool:
    # Reparenting changes getppid(); comparing with the pid we were given catches it.
    return _PARENT is not None and os.getppid() != _PARENT


def _init_worker(parent_pid: int, poll_s: float, pool_stop: Any) -> None:
    global _PARENT, _POOL_STOP
    _PARENT, _POOL_STOP = parent_pid, pool_stop
    _set_handlers(signal.SIG_IGN)  # idle: the parent's stop keeps further tasks from starting
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)  # blocked since the spawn

    def watch() -> None:
        while not _parent_gone():
            threading.Event().wait(poll_s)
        if not _BUSY:
            os._exit(0)
        os.kill(os.getpid(), signal.SIGTERM)  # the task saves and stops; _run_task exits then

    threading.Thread(target=watch, name="gp2-parent-watch", daemon=True).start()


def _run_task(fn: Any, args: tuple, kwargs: dict) -> Any:
    """A task in a worker: not started once the pool was stopped, interrupted by a stop signal
    until its trainer takes the signals over; the process exits after it when the parent is
    gone."""
    global _BUSY
    if _POOL_STOP is not None and _POOL_STOP.value:
        raise TaskStopped(_POOL_STOP.value)
    _BUSY = True
    _set_handlers(_interrupt_task)
    try:
        return fn(*args, **kwargs)
    except _Interrupt as stop:
        raise TaskStopped(stop.signum) from None
    finally:
        _set_handlers(signal.SIG_IGN)
        _BUSY = False
        if _parent_gone():
            os._exit(0)  # nobody is left to take the result


class StoppablePool(ProcessPoolExecutor):
    """A ``ProcessPoolExecutor`` whose ``with`` block forwards SIGTERM/SIGINT to its workers and
    cancels the tasks not yet started; ``stop_signal`` is the signal that arrived (or None)."""

    def __init__(self, workers: int, poll_s: float) -> None:
        context = multiprocessing.get_context("spawn")
        # Written by the signal handler, read by the workers: no lock (one int, one writer).
        self._stop = context.Value("i", 0, lock=False)
        super().__init__(
            workers,
            mp_context=context,
            initializer=_init_worker,
            initargs=(os.getpid(), poll_s, self._stop),
        )
        self.stop_signal: int | None = None
        self._futures: list[Future] = []
        self._previous: dict[int, Any] = {}

    def submit(self, fn, /, *args, **kwargs) -> Future:
        # Workers are spawned here: with the stop signals blocked until their handlers are set,
        # a signal in between is neither lost nor fatal to them.
        with stop_signals_blocked():
            future = super().submit(_run_task, fn, args, kwargs)
        self._futures.append(future)
        return future

    def _forward(self, signum: int, frame: Any) -> None:
        self.stop_signal = signum
        self._stop.value = signum  # no task starts after this
        for future in self._futures:
            future.cancel()  # not yet started; a running one goes on to save
        for pid in list(getattr(self, "_processes", None) or {}):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signum)

    def __enter__(self) -> StoppablePool:
        if threading.current_thread() is threading.main_thread():
            self._previous = {s: signal.signal(s, self._forward) for s in STOP_SIGNALS}
        return self

    def __exit__(self, *exc: Any) -> None:
        try:
            super().__exit__(*exc)  # waits for the workers
        finally:
            for signum, handler in self._previous.items():
                signal.signal(signum, handler)


def spawn_pool(workers: int, poll_s: float = PARENT_POLL_S) -> StoppablePool:
    """A pool of ``workers`` spawned processes (spawn, not fork: a forked child inherits the
    parent's OpenMP pool state and can hang) that follow the rules of the module doc; their
    parent's death reaches them within ``poll_s`` seconds."""
    return StoppablePool(workers, poll_s)
