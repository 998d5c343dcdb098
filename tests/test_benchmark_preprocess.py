"""The preprocessing benchmark's bookkeeping (gp2.bench.preprocess): the ABBA schedule, where the
workers' time went (the per-item timeline), and the table's breakdown of it; the timed runs
themselves are the benchmark's, not a test's."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gp2.bench.preprocess import preprocess_scaling_run, schedule, shape_row, slot_shares
from gp2.bench.preprocess_runs import TimedWork, timeline


def test_the_schedule_alternates_one_and_two_workers_abba_then_the_reference():
    one, two, reference = (1, 1), (2, 1), (1, None)
    assert schedule(2) == [one, two, two, one, reference]
    assert schedule(3) == [one, two, two, one, one, two, reference]


def test_the_timeline_splits_the_slot_time_into_items_first_wait_tail_and_gaps(tmp_path):
    (tmp_path / "100.txt").write_text("3.0 5.0 2.0\n1.0 3.0 1.9\n")  # any order
    (tmp_path / "200.txt").write_text("1.5 4.0 2.4\n")
    figures = timeline(tmp_path, start=0.5, end=5.0, workers=2)
    assert figures == {
        "item_wall_s": pytest.approx(6.5 / 3, abs=1e-3),
        "item_cpu_s": pytest.approx(6.3 / 3, abs=1e-3),
        "first_item_after_s": 0.5,
        "idle_slot_s": 2.5,  # 2 slots x 4.5 s - 6.5 s in items
        "tail_slot_s": 1.0,  # worker 200 idle from 4.0 to the end
    }
    idle_worker = timeline(tmp_path, start=0.5, end=5.0, workers=3)
    assert idle_worker["tail_slot_s"] == 5.5 and idle_worker["idle_slot_s"] == 7.0


def test_timed_work_records_each_item_in_its_process_file_and_returns_the_result(tmp_path):
    work = TimedWork(lambda payload: payload * 2, tmp_path)
    assert work(21) == 42 and work(1) == 2
    (record,) = tmp_path.glob("*.txt")
    lines = [list(map(float, line.split())) for line in record.read_text().splitlines()]
    assert len(lines) == 2 and all(stop >= begin and cpu >= 0 for begin, stop, cpu in lines)


def test_the_breakdown_rebuilds_the_idle_share_from_the_two_worker_runs():
    runs = [
        {"workers": 2, "pool": True, "seconds": 10.0, "idle_slot_s": 2.0, "tail_slot_s": 1.0,
         "first_item_after_s": 0.25, "frames": 10},
        {"workers": 1, "pool": True, "seconds": 7.0, "idle_slot_s": 5.0, "tail_slot_s": 5.0,
         "first_item_after_s": 1.0, "frames": 5},
    ]  # fmt: skip
    shares = slot_shares(runs)
    assert shares == pytest.approx({"idle": 0.1, "tail": 0.05, "first": 0.025, "gap_s": 0.05})


def timed_run(folder: Path, workers: int, end: float, items: dict[str, list[tuple]]) -> dict:
    """A run as the benchmark records it, from per-process item lines written to ``folder``."""
    folder.mkdir()
    for process, lines in items.items():
        (folder / f"{process}.txt").write_text("".join(f"{a} {b} {c}\n" for a, b, c in lines))
    frames = sum(len(lines) for lines in items.values())
    cpu = sum(c for lines in items.values() for _, _, c in lines)
    return {"workers": workers, "cv_threads": 1, "pool": True, "frames": frames, "seconds": end,
            "frames_per_s": frames / end, "cpu_s": cpu, "others_cpu_s": 0.0,
            **timeline(folder, 0.0, end, workers)}  # fmt: skip


def test_the_breakdown_gives_back_a_known_scaling_and_each_of_its_factors(tmp_path):
    # 1 worker: 3 items of 2.0 s wall and 1.9 s CPU from 0.5 s on, 0.1 s apart, done at 7 s.
    # 2 workers: 3 items each of 2.4 s wall and 2.2 s CPU (slower beside the other, and robbed
    # of CPU), from 0.5 and 0.6 s on, done at 8 s: 6 / 8 against 3 / 7 frames/s is 1.75x.
    one = timed_run(tmp_path / "one", 1, 7.0, {"1": [(0.5, 2.5, 1.9), (2.6, 4.6, 1.9),
                                                     (4.7, 6.7, 1.9)]})  # fmt: skip
    a = [(0.5, 2.9, 2.2), (3.0, 5.4, 2.2), (5.5, 7.9, 2.2)]
    b = [(0.6, 3.0, 2.2), (3.1, 5.5, 2.2), (5.6, 8.0, 2.2)]
    two = timed_run(tmp_path / "two", 2, 8.0, {"1": a, "2": b})
    reference = {**one, "pool": False, "cv_threads": 2}
    kernel = {"ratio_2_vs_1": 2.0, "cpu_s_per_call": [1.0, 1.0], "round_ratios": [2.0]}
    row = shape_row("holopix50k", [one, two, reference], kernel)
    assert row["ratio_2_vs_1"] == 1.75 and row["round_ratios"] == [1.75]
    result = {"machine": {"cpu_count": 2, "cpu": "CPU", "opencv": "5"}, "command": "bench",
              "date": "2026-01-01T00:00:00+00:00", "loadavg_before": None, "per_worker": 3,
              "rounds": 1, "compute_ceiling": {"ratio_2_vs_1": 2.0}, "shapes": [row]}  # fmt: skip
    (tmp_path / "run.json").write_text(json.dumps(result))
    breakdown = preprocess_scaling_run(tmp_path, "run.json").splitlines()[-1]
    # CPU per item 1.9 -> 2.2 s; CPU per wall s 0.95 -> 2.2 / 2.4; no item 1 of 7 -> 1.6 of 16 s;
    # tail 0.1 of 16 s; the first wait 2 x 0.5 of 16 s; gaps (1.6 - 0.1 - 1.0) / 6 items.
    assert breakdown == (
        "| holopix50k | 1.90 → 2.20 | 0.950 → 0.917 | 14.3 → 10.0 % | 0.6 % | 6.2 % | 83 ms "
        "| 1.75× | 1.75× |"
    )
