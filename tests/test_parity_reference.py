"""The official README's numbers as data (in gp2's units, on gp2's headline metrics, agreeing with
the paper), and eval.py --reference printing them beside gp2's."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from gp2.evaluation.protocols import get_protocol
from gp2.evaluation.reference import compare_lines, reference_row
from gp2.models import model_names
from gp2.models.convert import OFFICIAL_GP2_MODELS
from gp2.structures import Alignment
from tests.test_eval_e2e import evaluate
from tests.test_parity_eval import write_diw_predictions

ROOT = Path(__file__).resolve().parents[1]


# The README's columns: NYU and TUM delta>1.25 error, Sintel relative error, DIW WHDR, ETH3D
# relative error; each must be the headline metric gp2's protocol scores, or the diff compares
# two different metrics.
README_METRICS = {"nyu": "delta1_err", "tum": "delta1_err", "sintel": "rel", "diw": "whdr",
                  "eth3d": "rel"}  # fmt: skip


def paper_table1_b5() -> dict[str, float]:
    """The GP² paper's Table 1 row of B5-LRN as docs/design.md §6 quotes it: a second
    publication of the model the README's table lists, at three decimals."""
    text = (ROOT / "docs" / "design.md").read_text(encoding="utf-8")
    row = re.search(r"Paper targets \(Table 1,.*?B5-LRN.*?: (.*?); LeReS", text, re.S)
    names = {"NYU": "nyu", "TUM": "tum", "Sintel": "sintel", "ETH3D": "eth3d"}
    pairs = re.findall(r"([\w-]+) (0\.\d{3})", row[1])
    return {names[name]: float(value) for name, value in pairs if name in names}


def test_every_released_model_has_a_row_of_fractions_on_the_protocols_headline_metrics():
    for model in OFFICIAL_GP2_MODELS:
        assert model in model_names()
        row = reference_row("official", model)
        assert row.alignment is Alignment.SCALE and set(row.values) == set(README_METRICS)
        assert all(0 < value < 1 for value in row.values.values()), (model, row.values)
    assert {name: get_protocol(name).headline for name in README_METRICS} == README_METRICS
    assert reference_row("official", "tiny_lrn") is None
    with pytest.raises(KeyError, match="official"):
        reference_row("paper", "b5_lrn")


def test_the_readme_row_of_b5_agrees_with_the_papers_table_1():
    paper = paper_table1_b5()
    assert set(paper) == {"nyu", "tum", "sintel", "eth3d"}
    readme = reference_row("official", "b5_lrn").values
    for name, value in paper.items():
        assert abs(readme[name] - value) <= 0.0005 + 1e-12, (name, readme[name], value)


def test_lines_give_the_difference_for_the_datasets_both_have():
    results = {"eth3d": {"scale": {"rel": 0.160}}, "ibims1": {"scale": {"rel": 0.1}}}
    lines = compare_lines(reference_row("official", "b5_lrn"), results)
    assert len(lines) == 2 and "README" in lines[0]
    assert "gp2 0.1600" in lines[1] and "official 0.1540" in lines[1] and "+0.0060" in lines[1]


def test_eval_script_prints_the_reference_row(tmp_path, capsys):
    write_diw_predictions(tmp_path)
    capsys.readouterr()
    evaluate(tmp_path / "out2", ["diw"], {"diw": str(tmp_path / "diw")},
             predictions=tmp_path / "pred", space="disparity", name="b5_lrn",
             reference="official", reference_model="b5_lrn")  # fmt: skip
    printed = capsys.readouterr().out
    # Disparity predictions default to scale_shift in table.md; the reference reads scale.
    assert "gp2 0.3333  official 0.1256  diff +0.2077" in printed
