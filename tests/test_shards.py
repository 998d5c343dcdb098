"""Preprocessing that scales out (gp2.data.shards): the partition, resumable progress records,
the merge, and the two stereo passes (Holopix50k via make_manifest.py, 3D video via
prepare_stereo_movies.py) sharded, on worker pools, killed and rerun."""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np
import pytest

from gp2.cli import run
from gp2.data import manifest_cli, movies, movies_cli, shards
from gp2.data.adapters import holopix50k
from gp2.data.manifest import write_manifest
from gp2.data.shards import ItemResult, ProgressLog, Shard, ShardJob, merge_shards, run_shard
from tests.fixtures import train_datasets as fx

REPO = Path(__file__).resolve().parents[1]
MOVIE_OPTIONS = [
    "--every-s",
    "1",
    "--skip",
    "0",
    "--num-disparities",
    "32",
    "--min-disparity",
    "-8",
]


def _job(folder: Path, num: int = 5) -> ShardJob:
    return ShardJob(folder, tuple(f"item{k}" for k in range(num)), {"setting": 1}, name="toy")


def _toy_tasks(job: ShardJob):
    return lambda positions: ((at, job.items[at]) for at in positions)


def _toy_work(item: str) -> ItemResult:
    return ItemResult({"a": item}, "kept") if item != "item3" else ItemResult(None, "dropped")


# --- the partition and the records ----------------------------------------------------------


@pytest.mark.parametrize("text", ["3/2", "2/2", "-1/2", "0/0", "a/b", "1", "1/2/3", ""])
def test_a_bad_shard_is_an_error_that_shows_the_form(text):
    with pytest.raises(ValueError, match=r"expected I/N with 0 <= I < N .*--shard 0/4"):
        Shard.parse(text)


def test_shards_partition_the_items_into_disjoint_contiguous_blocks_that_cover_them():
    assert Shard.parse("1/3") == Shard(1, 3) and str(Shard(1, 3)) == "1/3"
    for total in range(0, 23):
        for count in range(1, 8):
            blocks = [Shard(i, count).block(total) for i in range(count)]
            assert [at for b in blocks for at in b] == list(range(total))  # in order, once each
            assert all(b.step == 1 for b in blocks)
            sizes = [len(b) for b in blocks]
            assert max(sizes) - min(sizes) <= 1


def test_a_record_resumes_ignores_a_torn_line_and_restarts_for_another_job(tmp_path):
    job = _job(tmp_path)
    log = ProgressLog(job, Shard())
    log.append(0, ItemResult({"a": "item0"}, "kept"))
    log.append(1, ItemResult(None, "dropped"))
    log.close()
    with open(job.record_path(Shard()), "a") as handle:
        handle.write('{"at": 2, "item": "item2", "ro')  # a kill in the middle of a line
    reopened = ProgressLog(job, Shard())
    assert reopened.done == {0: ItemResult({"a": "item0"}, "kept"), 1: ItemResult(None, "dropped")}
    reopened.close()
    assert job.record_path(Shard()).read_text().endswith("\n")  # the torn tail is gone
    other = ShardJob(tmp_path, job.items, {"setting": 2}, name="toy")
    assert other.key != job.key
    assert ProgressLog(other, Shard()).done == {}


def test_a_killed_item_leaves_the_others_recorded_and_a_rerun_does_only_the_rest(tmp_path):
    job, calls = _job(tmp_path, 6), []

    def failing_at_item4(item: str) -> ItemResult:
        calls.append(item)
        if item == "item4":
            raise RuntimeError("killed")
        return _toy_work(item)

    with pytest.raises(RuntimeError, match="killed"):
        run_shard(job, Shard(), _toy_tasks(job), failing_at_item4)
    calls.clear()
    done = run_shard(
        job, Shard(), _toy_tasks(job), lambda item: calls.append(item) or _toy_work(item)
    )
    assert calls == ["item4", "item5"] and sorted(done) == list(range(6))


def test_merge_restores_item_order_and_names_the_fix_for_a_missing_or_unfinished_shard(tmp_path):
    job = _job(tmp_path, 7)
    run_shard(job, Shard(), _toy_tasks(job), _toy_work)
    one_run = merge_shards(job, 1)
    assert [r.row["a"] if r.row else None for r in one_run] == [
        "item0", "item1", "item2", None, "item4", "item5", "item6"
    ]  # fmt: skip
    sharded = _job(tmp_path / "sharded", 7)
    with pytest.raises(FileNotFoundError, match=r"no shard records to merge.*--shard I/N"):
        merge_shards(sharded)
    run_shard(sharded, Shard(2, 3), _toy_tasks(sharded), _toy_work)
    with pytest.raises(FileNotFoundError, match=r"shard 0/3 has no record .*--shard 0/3"):
        merge_shards(sharded)
    run_shard(sharded, Shard(0, 3), _toy_tasks(sharded), _toy_work)
    log = ProgressLog(sharded, Shard(1, 3))  # started, one of its two items done
    log.append(2, _toy_work("item2"))
    log.close()
    with pytest.raises(ValueError, match=r"shard 1/3 is unfinished \(1 of 2 items .*--shard 1/3"):
        merge_shards(sharded)
    run_shard(sharded, Shard(1, 3), _toy_tasks(sharded), _toy_work)
    assert merge_shards(sharded) == one_run
    run_shard(sharded, Shard(0, 2), _toy_tasks(sharded), _toy_work)
    with pytest.raises(ValueError, match="records of 2 and 3 shards: delete"):
        merge_shards(sharded)
    foreign = ShardJob(sharded.folder, sharded.items, {"setting": 9}, name="toy")
    with pytest.raises(ValueError, match="other settings .* rerun shard 0/3"):
        merge_shards(foreign, 3)


def _quick_or_last(payload: tuple[str, str]) -> ItemResult:
    """item0 waits (up to 20 s) until the 7 others have run: only a pool whose free worker
    takes the next item, not one that splits the items among the workers up front, lets it."""
    item, folder = payload
    if item != "item0":
        (Path(folder) / item).write_text(str(os.getpid()))
        return ItemResult(None, "quick")
    deadline = time.monotonic() + 20.0
    while len(list(Path(folder).glob("item*"))) < 7 and time.monotonic() < deadline:
        time.sleep(0.01)
    return ItemResult(
        {"pid": str(os.getpid())}, "waited" if time.monotonic() < deadline else "starved"
    )


def test_a_free_worker_takes_the_next_item_so_a_slow_item_holds_back_no_other(tmp_path):
    job, marks = _job(tmp_path / "job", 8), tmp_path / "marks"
    marks.mkdir()
    tasks = lambda positions: ((at, (job.items[at], str(marks))) for at in positions)  # noqa: E731
    done = run_shard(job, Shard(), tasks, _quick_or_last, workers=2)
    assert done[0].note == "waited"
    quick_pids = {path.read_text() for path in marks.glob("item*")}
    assert len(quick_pids) == 1 and quick_pids != {done[0].row["pid"]}  # the other worker did all 7
    assert [r.note for _, r in sorted(done.items())] == ["waited"] + ["quick"] * 7


def _blur_threads(item: str) -> ItemResult:
    cv2.GaussianBlur(np.ones((2000, 2000), np.float32), (0, 0), 3)
    return ItemResult(None, f"threads {cv2.getNumThreads()}")


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="counts threads in /proc")
def test_workers_fork_from_a_process_without_opencv_pool_threads(tmp_path):
    # A child forked while OpenCV's pool threads wait on their condition variable blocks for
    # ever in its first cv2.setNumThreads (the pool's initializer), at random: so the guard
    # must leave no such thread at the fork, and the pool must fork inside it.
    def threads() -> int:  # those not started by Python (tqdm's and the pool's are)
        return len(list(Path("/proc/self/task").iterdir())) - threading.active_count()

    before = cv2.getNumThreads()
    try:
        cv2.setNumThreads(2)
        alone = threads()
        _blur_threads("parent")
        assert threads() == alone + 1  # OpenCV's pool thread, waiting for the next job
        with shards.opencv_fork_guard():
            assert threads() == alone and cv2.getNumThreads() == 1
        assert cv2.getNumThreads() == 2
        seen, fork_guard = [], shards.opencv_fork_guard

        @contextmanager
        def watched_guard():
            with fork_guard():
                seen.append(threads())
                yield
                seen.append(len(multiprocessing.active_children()))

        job = _job(tmp_path, 3)
        with pytest.MonkeyPatch.context() as patch:
            patch.setattr(shards, "opencv_fork_guard", watched_guard)
            done = run_shard(job, Shard(), _toy_tasks(job), _blur_threads, workers=2)
        assert seen == [alone, 2]  # both workers forked inside the guard, with no pool thread
        assert [r.note for r in done.values()] == ["threads 1"] * 3
        assert cv2.getNumThreads() == 2  # the parent's setting is back
    finally:
        cv2.setNumThreads(before)


# --- Holopix50k through make_manifest.py ----------------------------------------------------


def _holopix(tmp_path: Path, num: int = 6) -> Path:
    return fx.write_holopix50k(tmp_path / "hp", num=num)["root"]


def _manifest(root: Path, out: Path, cache: Path, monkeypatch, **options) -> Path:
    monkeypatch.setenv("GP2_CACHE_DIR", str(cache))  # every run matches from scratch
    return manifest_cli.make_manifest("holopix50k", root, "train", out, **options)


def test_holopix_shards_merged_and_two_workers_give_the_one_run_manifest_byte_for_byte(
    tmp_path, monkeypatch
):
    root = _holopix(tmp_path)
    single = _manifest(root, tmp_path / "single", tmp_path / "c1", monkeypatch).read_bytes()
    for index in (1, 0):  # one after the other, in any order
        _manifest(root, tmp_path / "sharded", tmp_path / "c2", monkeypatch, shard=Shard(index, 2))
    merged = _manifest(root, tmp_path / "sharded", tmp_path / "c2", monkeypatch, merge=True)
    assert merged.read_bytes() == single
    pooled = _manifest(root, tmp_path / "pooled", tmp_path / "c3", monkeypatch, workers=2)
    assert pooled.read_bytes() == single
    for cache in ("c2", "c3"):  # the same disparity, whichever process computed it
        for npz in sorted((tmp_path / "c1").rglob("*.npz")):
            twin = tmp_path / cache / npz.relative_to(tmp_path / "c1")
            with np.load(npz) as a, np.load(twin) as b:
                assert np.array_equal(a["disparity"], b["disparity"])
    rows = holopix50k.Holopix50k.scan(root, "train")
    plain = write_manifest(
        tmp_path / "plain.txt",
        "holopix50k",
        "train",
        ("left", "right"),
        rows,
        root=str(root.resolve()),
    )
    assert plain.read_bytes() == single  # what make_manifest wrote before it was sharded
    assert single.count(b"\n") == 6 + 6  # six header lines, six kept pairs (the flat one dropped)


def test_bad_shard_use_is_a_one_line_error_naming_the_fix(tmp_path, monkeypatch, capsys):
    root = _holopix(tmp_path, num=2)
    monkeypatch.setenv("GP2_CACHE_DIR", str(tmp_path / "cache"))
    main = manifest_cli.main
    base = ["holopix50k", "--root", str(root), "--out-dir", str(tmp_path / "m")]

    def one_line_error(extra: list[str], code: int) -> str:
        capsys.readouterr()
        assert run(main, [*base, *extra]) == code
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("error: "), err
        return err

    assert "--shard 3/2: expected I/N with 0 <= I < N" in one_line_error(["--shard", "3/2"], 10)
    assert "--workers must be at least 1" in one_line_error(["--workers", "0"], 10)
    assert "run it without --shard" in one_line_error(["--merge", "--shard", "0/2"], 10)
    assert "no shard records to merge" in one_line_error(["--merge"], 7)
    assert run(main, [*base, "--shard", "0/2"]) == 0
    assert (
        "shard 1/2 has no record" in (err := one_line_error(["--merge"], 7))
        and "run it with --shard 1/2 (it resumes), then merge again" in err
    )


DRIVER = """
import os, signal, sys
from gp2.data import manifest_cli, shards
kill_after = int(sys.argv[1])
append, calls = shards.ProgressLog.append, []
def append_then_kill(self, position, result):
    append(self, position, result)
    calls.append(position)
    if len(calls) == kill_after:  # as a scheduler kills a job: every process, no cleanup
        os.killpg(os.getpgrp(), signal.SIGKILL)
shards.ProgressLog.append = append_then_kill
manifest_cli.main(sys.argv[2:])  # the command line, with the scheduler's kill planted
"""


def test_a_sharded_job_killed_with_sigkill_loses_at_most_one_item_per_worker(tmp_path, monkeypatch):
    root, workers, cache = _holopix(tmp_path, num=10), 2, tmp_path / "cache"
    out = tmp_path / "sharded"
    env = {**os.environ, "PYTHONPATH": str(REPO), "GP2_CACHE_DIR": str(cache)}
    args = ["holopix50k", "--root", str(root), "--out-dir", str(out), "--shard", "1/2"]
    command = [sys.executable, "-c", DRIVER, "2", *args, "--workers", "2"]
    killed = subprocess.run(command, env=env, start_new_session=True, capture_output=True)
    assert killed.returncode == -signal.SIGKILL, killed.stderr.decode()[-2000:]
    record = out / "holopix50k" / "train.shards" / "shard-00001-of-00002.jsonl"
    recorded = {json.loads(line)["item"] for line in record.read_text().splitlines()[1:]}
    block = holopix50k.Holopix50k.scan_items(root, "train")[5:]  # 11 pairs: shard 1/2 is 5..10
    computed = {item for item in block if any(cache.rglob(f"{holopix50k.pair_id(item)}.*.npz"))}
    assert len(recorded) == 2 and recorded <= computed  # killed right after the 2nd record
    assert len(computed - recorded) <= workers  # finished but unrecorded: one per worker at most

    monkeypatch.setenv("GP2_CACHE_DIR", str(cache))
    redone, scan_item = [], holopix50k.Holopix50k.scan_item.__func__

    def counted(cls, r, s, item):
        redone.append(item)
        return scan_item(cls, r, s, item)

    monkeypatch.setattr(holopix50k.Holopix50k, "scan_item", classmethod(counted))
    make_manifest = manifest_cli.make_manifest
    make_manifest("holopix50k", root, "train", out, shard=Shard(1, 2))  # the rerun
    assert redone == [item for item in block if item not in recorded]
    make_manifest("holopix50k", root, "train", out, shard=Shard(0, 2))
    merged = make_manifest("holopix50k", root, "train", out, merge=True).read_bytes()
    monkeypatch.setenv("GP2_CACHE_DIR", str(tmp_path / "fresh"))
    assert merged == make_manifest("holopix50k", root, "train", tmp_path / "single").read_bytes()


# --- 3D video through prepare_stereo_movies.py ---------------------------------------------


def _write_sbs_video(path: Path, height: int = 64, width: int = 128) -> None:
    """8 s at 1 fps, full side-by-side: textured scenes with a 4 px background and a 20 px
    object, and at second 5 a uniform frame (no valid disparity: rejected)."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 1, (2 * width, height))
    assert writer.isOpened()
    for second in range(8):
        if second == 5:
            left = right = np.full((height, width, 3), 128, np.uint8)
        else:
            left, right, _ = fx.stereo_pair(height, width, seed=second, far_px=4, near_px=20)
        writer.write(cv2.cvtColor(np.concatenate([left, right], axis=1), cv2.COLOR_RGB2BGR))
    writer.release()


def _prepare(videos: list[Path], out: Path, *extra: str) -> int:
    return movies_cli.main([*map(str, videos), "--out", str(out), *MOVIE_OPTIONS, *extra])


def _dataset_files(out: Path) -> dict[str, bytes]:
    files = [p for p in out.rglob("*") if p.is_file() and ".shards" not in p.parts]
    return {str(p.relative_to(out)): p.read_bytes() for p in files if p.name != "summary.json"}


def _summary(out: Path) -> dict:
    summary = json.loads((out / "train" / "summary.json").read_text())
    return {k: v for k, v in summary.items() if k != "manifest"}


def test_movie_shards_on_two_workers_merged_give_the_one_run_dataset_byte_for_byte(tmp_path):
    videos = [tmp_path / "b film.avi", tmp_path / "a_film.avi"]  # not in name order
    for video in videos:
        _write_sbs_video(video)
    assert _prepare(videos, tmp_path / "single") == 0
    summary = _summary(tmp_path / "single")
    assert summary["sampled"] == 16 and summary["rejected"] == {"rejected: no valid disparity": 2}
    single = _dataset_files(tmp_path / "single")
    manifest = single["data_manifests/stereo_movies/train.txt"].decode().splitlines()
    assert manifest[5].startswith("train/a_film/image/000000.png")  # videos sorted by name
    assert len(manifest) == 5 + summary["kept"] and len(single) == 1 + 3 * summary["kept"]
    for index in (0, 2, 1):
        assert (
            _prepare(videos, tmp_path / "sharded", "--shard", f"{index}/3", "--workers", "2") == 0
        )
    assert not (tmp_path / "sharded" / "data_manifests").exists()  # only the merge writes it
    assert _prepare(videos, tmp_path / "sharded", "--merge") == 0
    assert _dataset_files(tmp_path / "sharded") == single
    assert _summary(tmp_path / "sharded") == summary


def test_a_movie_job_interrupted_mid_item_resumes_to_the_same_dataset(tmp_path, monkeypatch):
    video = tmp_path / "film.avi"
    _write_sbs_video(video)
    assert _prepare([video], tmp_path / "single") == 0
    prepare_frame, seen, interrupted = movies.prepare_frame, [], []

    def dies_at_frame_3(task):
        seen.append(task.index)
        if task.index == 3 and not interrupted:
            interrupted.append(task.index)
            raise KeyboardInterrupt  # Ctrl-C in the middle of frame 3, the first time
        return prepare_frame(task)

    monkeypatch.setattr(movies_cli, "prepare_frame", dies_at_frame_3)
    with pytest.raises(KeyboardInterrupt):
        _prepare([video], tmp_path / "resumed")
    seen.clear()
    assert _prepare([video], tmp_path / "resumed") == 0
    assert seen == [3, 4, 5, 6, 7]  # frames 0-2 were recorded and are not matched again
    assert _dataset_files(tmp_path / "resumed") == _dataset_files(tmp_path / "single")
    assert shards.note_counts([ItemResult(None, "x"), ItemResult({}, "kept")]) == {
        "kept": 1,
        "x": 1,
    }
