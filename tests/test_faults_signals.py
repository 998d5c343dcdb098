"""Stop signals as clusters send them: to the whole process group (scancel, preemption,
systemd, Ctrl-C), during a wait for data, and to the parent of the parallel demo."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch
import yaml

from gp2.config import from_dict
from gp2.engine.trainer import Trainer
from tests.test_trainer import REPO, tiny_tree

SIZE = [32, 32]
pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")


def small_tree(run_dir: Path, max_steps: int, **sections) -> dict:
    """``tiny_tree`` at 32 px, on one thread (so that runs in other processes sum the same)."""
    tree = tiny_tree(run_dir, max_steps, **sections)
    tree["data"]["train"][0]["options"]["size"] = SIZE
    tree["data"]["crop_size"] = SIZE
    tree["train"]["num_threads"] = 1
    return tree


@pytest.fixture
def keep_num_threads():
    """The trainer sets torch's thread count of this process; put it back afterwards."""
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


def wait_for(predicate, timeout_s: float, poll_s: float = 0.05) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(poll_s)
    return predicate()


def start_script(config: Path, tree: dict, *overrides: str, **popen) -> subprocess.Popen:
    """``scripts/train.py --config config`` as a user types it, stdout and stderr piped."""
    config.write_text(yaml.safe_dump(tree))
    command = [sys.executable, str(REPO / "scripts" / "train.py"), "--config", str(config)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.Popen(
        [*command, *overrides], cwd=REPO, env=env, text=True,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, **popen,
    )  # fmt: skip


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:  # a zombie has exited; it only awaits its reaper
            return f.read().rpartition(")")[2].split()[0] != "Z"
    except OSError:
        return False


def descendants(pid: int) -> set[int]:
    """Every process below ``pid`` (children of all its threads, recursively)."""
    found: set[int] = set()
    todo = [pid]
    while todo:
        parent = todo.pop()
        for children in Path(f"/proc/{parent}/task").glob("*/children"):
            try:
                kids = {int(c) for c in children.read_text().split()}
            except OSError:
                continue
            todo.extend(kids - found)
            found |= kids
    return found


def saved_step(path: Path) -> int:
    return torch.load(path, weights_only=True)["trainer"]["step"]


@pytest.mark.parametrize(("signum", "workers"), [(signal.SIGTERM, 2), (signal.SIGINT, 1)])
def test_a_group_signal_with_loader_workers_saves_at_its_step_and_resumes_exactly(
    tmp_path, signum, workers, keep_num_threads
):
    run_dir = tmp_path / "run"
    tree = small_tree(run_dir, 100_000, train={"save_every": 2, "keep_last": 1})
    tree["data"]["num_workers"] = workers
    process = start_script(tmp_path / "run.yaml", tree, start_new_session=True)
    try:
        assert wait_for(lambda: (run_dir / "step_00000002.pt").exists(), 120), "no training"
        workers_seen = descendants(process.pid)
        os.killpg(process.pid, signum)  # what scancel and systemd do: the whole group
        stdout, stderr = process.communicate(timeout=60)
    finally:
        process.kill()
    name = signal.Signals(signum).name
    assert process.returncode == 128 + signum, stderr
    assert "Traceback" not in stderr and "DataLoader worker" not in stderr, stderr
    line = next(line for line in stdout.splitlines() if line.startswith(f"{name} at step"))
    step = int(line.split()[3].rstrip(":"))
    assert 2 <= step == saved_step(run_dir / "last.pt")
    assert len(workers_seen) >= workers
    assert wait_for(lambda: not any(alive(pid) for pid in workers_seen), 10)
    # Resumed in this process (no workers: the batches do not depend on them) it continues
    # exactly as a run that was never stopped.
    resumed = Trainer(from_dict(small_tree(run_dir, step + 2, train={"resume_changes": "allow"})))
    resumed.fit()
    straight = Trainer(from_dict(small_tree(tmp_path / "straight", step + 2)))
    straight.fit()
    expected = straight.model.state_dict()
    for key, value in resumed.model.state_dict().items():
        assert torch.equal(value, expected[key]), key


class StallingDataset:
    """Wraps a training dataset; its ``stall_at``-th read blocks (a hung file system) until
    ``release`` is set."""

    def __init__(self, dataset, stall_at: int) -> None:
        self.dataset, self.stall_at, self.reads = dataset, stall_at, 0
        self.stalled, self.release = threading.Event(), threading.Event()

    def __len__(self) -> int:
        return len(self.dataset)

    def get(self, index, rng):
        self.reads += 1
        if self.reads == self.stall_at:
            self.stalled.set()
            self.release.wait()
        return self.dataset.get(index, rng)


def test_sigterm_during_a_stalled_read_saves_at_once_without_the_unread_batch(
    tmp_path, keep_num_threads
):
    trainer = Trainer(from_dict(small_tree(tmp_path, 1000)))
    stalling = StallingDataset(trainer.loader.dataset.datasets[0], stall_at=3 * 4 + 2)
    trainer.loader.dataset.datasets[0] = stalling  # in-process reads (no workers)
    finished, rescued = threading.Event(), []

    def stop_when_stalled() -> None:
        # Sent the moment the read blocks, so it may land just before the wait begins.
        if stalling.stalled.wait(60):
            os.kill(os.getpid(), signal.SIGTERM)
            if not finished.wait(20):  # the stop did not end the wait: end it, and fail
                rescued.append(True)
                stalling.release.set()

    thread = threading.Thread(target=stop_when_stalled, daemon=True)
    thread.start()
    try:
        summary = trainer.fit()
    finally:
        finished.set()
        stalling.release.set()
        thread.join()
    assert not rescued, "the stop waited for the stalled read"
    assert summary["interrupted"] and summary["signal"] == signal.SIGTERM
    assert summary["step"] == 3
    state = torch.load(tmp_path / "last.pt", weights_only=True)
    assert state["trainer"]["step"] == 3
    # The batch the read belonged to was not used: the resume draws it again.
    assert state["loader"][0]["sampler"]["num_global_draws"] == 3 * 4


DEMO = [
    "data.train.0.options.num=24",
    "eval.sets.0.options.num=3",
    "train.max_steps=100000",
    "train.save_every=3",
    "train.keep_last=1",
    "train.log_every=0",
    "train.image_every=0",
    "train.progress=false",
]


def test_sigterm_to_the_parallel_demo_stops_every_run_and_leaves_no_process(tmp_path):
    run_dir = tmp_path / "demo"
    command = [sys.executable, str(REPO / "scripts" / "train.py"), "--config", "demo_synthetic"]
    command += [*DEMO, f"train.run_dir={run_dir}"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    process = subprocess.Popen(
        command, cwd=REPO, env=env, text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    folders = [run_dir, run_dir / "utss_only"]
    try:
        # keep_last=1 deletes each step file at the next save: any one shows the run has saved.
        started = lambda: all(any(f.glob("step_*.pt")) for f in folders)  # noqa: E731
        assert wait_for(started, 180), "the runs did not start"
        below = descendants(process.pid)
        assert len(below) >= 2
        process.send_signal(signal.SIGTERM)  # the parent only, as `kill PID` does
        stdout, stderr = process.communicate(timeout=120)
    finally:
        process.kill()
    assert process.returncode == 143, stderr
    assert "Traceback" not in stderr, stderr
    for label, folder in (("gp2", run_dir), ("utss_only", run_dir / "utss_only")):
        step = saved_step(folder / "last.pt")
        assert f"  {label}: stopped at step {step} of 100000, saved {folder / 'last.pt'}" in stdout
    assert wait_for(lambda: not any(alive(pid) for pid in below), 10), "a process outlived it"
