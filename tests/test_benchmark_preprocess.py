"""The preprocessing benchmark's bookkeeping (gp2.bench.preprocess): the ABBA schedule, where the
workers' time went (the per-item timeline), and the table's breakdown of it; the timed runs
themselves are the benchmark's, not a test's."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gp2.bench.preprocess import item_means, schedule, slot_shares
from gp2.bench.preprocess_runs import TimedWork, timeline

ROOT = Path(__file__).resolve().parents[1]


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


@pytest.mark.parametrize("name", ["preprocess_scaling.json", "preprocess_scaling_repeat.json"])
def test_the_committed_runs_timelines_rebuild_their_measured_ratio(name):
    # wall = (time in items + slot time in no item) / workers, so the items' CPU, the CPU they
    # got per wall second and the idle shares must give back the ratio of the wall clocks.
    result = json.loads((ROOT / "docs" / "results" / name).read_text())
    for shape in result["shapes"]:
        runs = shape["runs"]
        (cpu1, got1), (cpu2, got2) = item_means(runs, 1), item_means(runs, 2)
        idle = [slot_shares(runs, workers)["idle"] for workers in (1, 2)]
        rebuilt = 2 * cpu1 / cpu2 * got2 / got1 * (1 - idle[1]) / (1 - idle[0])
        assert rebuilt == pytest.approx(shape["ratio_2_vs_1"], rel=2e-3), shape["shape"]
