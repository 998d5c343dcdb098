"""Inputs that would block training forever: a FIFO named by a manifest, a stopped loader
worker. Neither is waited on: the FIFO is never opened, the worker is named after
``data.loader_timeout_s``."""

from __future__ import annotations

import errno
import os
import signal
import threading
from pathlib import Path

import pytest

from gp2.config import from_dict
from gp2.data import build_dataset
from gp2.data.base import SkipLog
from gp2.engine.trainer import Trainer
from gp2.errors import SampleReadError, TrainingError
from tests.fixtures import train_datasets as fx
from tests.test_faults_signals import descendants, small_tree, wait_for


class ReaderWatch:
    """Whether anybody opened ``fifo`` for reading: a writer's non-blocking open succeeds only
    then. The writer closes at once, so such a reader sees an empty file instead of hanging."""

    def __init__(self, fifo) -> None:
        self.fifo, self.opened, self.done = fifo, False, threading.Event()
        self.thread = threading.Thread(target=self._watch, daemon=True)
        self.thread.start()

    def _watch(self) -> None:
        while not self.done.wait(0.01):
            try:
                fd = os.open(self.fifo, os.O_WRONLY | os.O_NONBLOCK)
            except OSError as err:
                assert err.errno == errno.ENXIO  # no reader: as it should be
                continue
            self.opened = True
            os.close(fd)

    def stop(self) -> bool:
        self.done.set()
        self.thread.join()
        return self.opened


def test_a_fifo_in_a_manifest_is_refused_at_load_and_skipped_at_read(tmp_path):
    truth = fx.write_redweb(tmp_path / "rw", num=3)
    image = truth["root"] / "ReDWeb_V1" / "Imgs" / "1000.jpg"
    image.unlink()
    os.mkfifo(image)
    watch = ReaderWatch(image)
    try:
        with pytest.raises(SampleReadError, match=r"train.txt:\d+: sample 1 \(image\): is a FIFO"):
            build_dataset("redweb", truth["root"], "train")
        dataset = build_dataset(
            "redweb", truth["root"], "train", on_error="skip", check_files=False
        )
        dataset.skip_log = SkipLog(tmp_path / "skipped.tsv")
        first = dataset[0]  # the FIFO's sample is skipped: the next one stands in
    finally:
        opened = watch.stop()
    assert not opened, "the FIFO was opened for reading"
    assert first["num_skipped"] == 1 and first["id"] != truth["ids"][0]
    ((_, path, reason),) = dataset.skip_log.entries()
    assert path == str(image) and "FIFO" in reason


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def test_a_stopped_loader_worker_is_named_after_the_loader_timeout(tmp_path):
    tree = small_tree(tmp_path, 1000, data={"num_workers": 1, "loader_timeout_s": 1.0})
    trainer = Trainer(from_dict(tree))
    before, stopped = descendants(os.getpid()), []

    def workers() -> set[int]:
        # Once a step is done the loader worker runs, and it is the child that runs this
        # process's command line (so would a child forked for git before its exec).
        if trainer.state.step < 1:
            return set()
        mine = Path("/proc/self/cmdline").read_bytes()
        return {pid for pid in descendants(os.getpid()) - before if _cmdline(pid) == mine}

    def stop_the_worker() -> None:
        if wait_for(workers, 60, poll_s=0.002):
            stopped.extend(workers())
            for pid in stopped:
                os.kill(pid, signal.SIGSTOP)

    thread = threading.Thread(target=stop_the_worker, daemon=True)
    thread.start()
    try:
        with pytest.raises(TrainingError) as err:
            trainer.fit()
    finally:
        thread.join()
        for pid in stopped:
            os.kill(pid, signal.SIGCONT)
        trainer.loader.close()
    (pid,) = stopped
    message = str(err.value)
    assert f"data loader worker 0 (pid {pid}, state T)" in message, message
    assert "data.loader_timeout_s=1 s" in message and f"kill -CONT {pid}" in message
    assert "\n" not in message
    assert wait_for(lambda: not descendants(os.getpid()) - before, 10)
