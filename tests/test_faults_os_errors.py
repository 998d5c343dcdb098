"""System errors in training are one line naming the file and the fix (``gp2.cli``): a name too
long for the file system, a read-only file system, a full disk or a file-size limit during a
save (the previous last.pt intact)."""

from __future__ import annotations

import contextlib
import errno
import os
import resource
import signal

import pytest
import torch

from gp2.cli import EXIT_CODES, exit_code, one_line, run
from gp2.config import from_dict
from gp2.data import build_dataset
from gp2.engine import checkpoint
from gp2.engine.checkpoint import load_checkpoint, save_checkpoint
from gp2.engine.trainer import Trainer
from tests.fixtures import train_datasets as fx
from tests.test_faults_paths import _rewrite_first_row
from tests.test_faults_signals import small_tree

OS_ERROR = dict((cls, code) for cls, code, _ in EXIT_CODES).get(OSError)


def _one_line(capsys) -> str:
    err = capsys.readouterr().err  # progress bars may come first
    (line,) = [line for line in err.splitlines() if line.startswith("error: ")]
    assert "Traceback" not in err
    return line


def test_a_name_too_long_in_a_manifest_names_its_line(tmp_path, capsys):
    truth = fx.write_redweb(tmp_path / "rw", num=2)
    manifest = truth["root"] / "data_manifests" / "redweb" / "train.txt"
    line_no = _rewrite_first_row(manifest, 0, "n" * 300 + ".jpg")
    code = run(lambda argv: build_dataset("redweb", truth["root"], "train"), [])
    assert code == OS_ERROR
    line = _one_line(capsys)
    assert f"train.txt:{line_no}: sample 1 (image)" in line and "[ENAMETOOLONG]" in line
    assert "shorten it" in line


def test_a_read_only_run_dir_is_one_line_naming_the_file(tmp_path, capsys, monkeypatch):
    run_dir = tmp_path / "ro"
    real_open = os.open

    def read_only(path, flags, *args, **kwargs):
        if str(path).startswith(str(run_dir)) and flags & (os.O_WRONLY | os.O_RDWR):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
        return real_open(path, flags, *args, **kwargs)

    monkeypatch.setattr(os, "open", read_only)
    code = run(lambda argv: Trainer(from_dict(small_tree(run_dir, 1))).fit(), [])
    assert code == OS_ERROR
    line = _one_line(capsys)
    assert f"{run_dir / '.lock'}: Read-only file system [EROFS]" in line
    assert "set train.run_dir" in line


def _state(size: int) -> dict:
    return {"model_config": {"name": "x"}, "model": {"w": torch.arange(float(size))}}


@contextlib.contextmanager
def _file_size_limit(nbytes: int):
    """``ulimit -f``: a write past ``nbytes`` fails with EFBIG (SIGXFSZ ignored, as a shell's
    ``trap '' XFSZ`` does), restored afterwards."""
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    previous = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, previous)


def test_a_save_past_the_file_size_limit_names_the_checkpoint_and_keeps_the_old_one(tmp_path):
    last = tmp_path / "last.pt"
    save_checkpoint(last, _state(1000))
    with _file_size_limit(200_000), pytest.raises(OSError) as err:
        save_checkpoint(last, _state(100_000))  # 400 kB: the kernel refuses the rest
    assert err.value.errno == errno.EFBIG and err.value.filename == str(last)
    assert torch.equal(load_checkpoint(last)["model"]["w"], torch.arange(1000.0))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last.pt"]  # no temp file left
    line = _cli_line(err.value)
    assert f"{last}: File too large (writing a checkpoint; the previous last.pt is intact)" in line
    assert "[EFBIG]" in line and "ulimit -f" in line


class _FullDisk:
    """A file whose writes fail with ENOSPC after ``room`` bytes, as on a full disk."""

    def __init__(self, handle, room: int) -> None:
        self.handle, self.room = handle, room

    def write(self, data) -> int:
        if len(data) > self.room:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.room -= len(data)
        return self.handle.write(data)

    def __getattr__(self, name):
        return getattr(self.handle, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.handle.close()


def test_a_full_disk_during_a_save_names_the_checkpoint_and_the_fix(tmp_path, monkeypatch):
    last = tmp_path / "last.pt"
    save_checkpoint(last, _state(1000))
    full = lambda *args: _FullDisk(open(*args), 50_000)  # noqa: E731, SIM115 (closed by exit)
    monkeypatch.setattr(checkpoint, "open", full, raising=False)
    with pytest.raises(OSError) as err:
        save_checkpoint(last, _state(100_000))
    assert err.value.errno == errno.ENOSPC and "unexpected pos" not in str(err.value)
    assert torch.equal(load_checkpoint(last)["model"]["w"], torch.arange(1000.0))
    line = _cli_line(err.value)
    assert f"{last}: No space left on device" in line and "free space on that file system" in line


def _cli_line(error: BaseException) -> str:
    """What ``gp2.cli.run`` prints after ``error: ``, once it checked the exit code."""
    assert exit_code(error) == OS_ERROR
    return one_line(error)
