"""The data-loading benchmark (gp2.bench.loader) end to end on the smallest run: its JSON has
what the tables read, and the tables render it."""

from __future__ import annotations

from gp2.bench.loader import loader_report
from gp2.fileio import write_json
from gp2.tables import TABLES


def test_a_tiny_run_writes_the_figures_its_tables_render(tmp_path):
    report = loader_report(["vga"], ["--shape", "vga"], workers=[0], batch_size=2, batches=1,
                           images=2)  # fmt: skip
    assert report["command"] == "python scripts/benchmark_data.py --shape vga"
    assert report["settings"] == {"crop": [384, 384], "batch_size": 2, "batches": 1,
                                  "images": 2, "threads_per_worker": 1}  # fmt: skip
    vga = report["shapes"]["vga"]
    assert vga["size"] == [480, 640] and vga["decode_factor"] == 1  # no reduced decode at VGA
    measured = vga["modes"]["reduced_decode"]
    assert set(measured["samples_per_s"]) == {"0"} and measured["samples_per_s"]["0"]["total"] > 0
    assert {"read", "transform", "collate"} == set(measured["stages_ms"])
    assert {"decode JPEG", "decode PNG 16-bit", "collate, reused shared memory"} <= set(
        measured["steps_cpu_ms"]
    )
    write_json(tmp_path / "loader.json", report)
    for name in ("loader", "loader_steps"):
        assert "\n| vga | " in TABLES.get(name)(tmp_path), name
