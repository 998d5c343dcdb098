"""The docs' tables are what their committed JSON renders to; the block mechanism round-trips."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gp2.evaluation import report
from gp2.experiments.doc_tables import BLOCK, fill_tables
from gp2.tables import TABLES, doc_files, fmt_loadavg, fmt_stats, load_results, markdown_table

ROOT = Path(__file__).resolve().parents[1]
DOCS = doc_files(ROOT)


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_committed_tables_equal_a_regeneration_from_their_json(doc):
    text = doc.read_text(encoding="utf-8")
    assert fill_tables(text, ROOT / "docs" / "results") == text, (
        f"{doc.name} is stale: run python scripts/make_tables.py"
    )


def test_every_marked_block_names_a_registered_table():
    names = [m["name"] for doc in DOCS for m in BLOCK.finditer(doc.read_text(encoding="utf-8"))]
    assert names, "the docs carry generated tables"
    for name in names:
        TABLES.get(name)  # a miss raises, naming the known tables


def test_fill_tables_replaces_only_the_marked_body(tmp_path):
    (tmp_path / "demo.json").write_text(
        json.dumps({"runs": {"gp2": dict.fromkeys(
            ("scale_delta1_err", "scale_shift_delta1_err", "shift_cost",
             "scale_right_angle_err_deg", "seconds"), 0.5)}})
    )  # fmt: skip
    text = "before\n<!-- table:demo -->\nstale\n<!-- /table:demo -->\nafter\n"
    filled = fill_tables(text, tmp_path)
    assert filled.startswith("before\n<!-- table:demo -->\n| run |")
    assert "stale" not in filled and filled.endswith("<!-- /table:demo -->\nafter\n")
    assert "| gp2 | 0.5000 | 0.5000 | 0.50000 | 0.5000 | 0.5 |" in filled  # shift: 5 decimals
    assert fill_tables(filled, tmp_path) == filled  # idempotent


def test_helpers_format_and_refuse_missing_files(tmp_path):
    assert fmt_stats({"mean": 0.12345, "std": 0.01, "n": 3}) == "0.123 ± 0.010"
    assert fmt_stats({"mean": None, "std": None, "n": 0}) == "–"
    assert markdown_table(["a", "b"], [["1", "2"]]) == "| a | b |\n|---|---|\n| 1 | 2 |\n"
    assert fmt_loadavg([0.5, 1.25, 2.0]) == "0.5/1.25/2.0" and fmt_loadavg(None) == "–"
    with pytest.raises(FileNotFoundError, match="nothing.json"):
        load_results(tmp_path, "nothing.json")


def test_the_evaluation_results_table_is_written_by_the_one_markdown_table():
    results = {"gp2": {"nyu": {"scale": {"delta1_err": 0.1}}}, "other": {}}
    table = report.results_table(results, alignment="scale")
    assert table == markdown_table(["method", "nyu δ>1.25", "rank"],
                                   [["gp2", "0.100", "1.00"], ["other", "–", "–"]])  # fmt: skip


def test_a_summary_with_the_old_alignment_names_reads_as_the_new_one_with_one_warning(tmp_path):
    result = {"delta1_err": 0.25}
    new = {"nyu": {"scale": result, "scale_shift": result, "default_alignment": "scale"}}
    old = {"nyu": {"uts": result, "utss": result, "default_alignment": "uts"}}
    (tmp_path / "new.json").write_text(json.dumps({"datasets": new}))
    (tmp_path / "old.json").write_text(json.dumps(old))
    with pytest.warns(UserWarning, match="old.json: an older summary") as caught:
        assert report.read_summary(tmp_path / "old.json") == new
    assert len(caught) == 1
    assert report.read_summary(tmp_path / "new.json") == new
