"""The official README's numbers as data, and eval.py --reference printing them beside gp2's."""

from __future__ import annotations

import pytest

from gp2.evaluation.reference import compare_lines, reference_row
from gp2.models import model_names
from gp2.models.convert import OFFICIAL_GP2_MODELS
from gp2.structures import Alignment
from tests.test_eval_e2e import evaluate
from tests.test_parity_eval import write_diw_predictions


def test_every_released_model_has_its_readme_row_in_gp2_units():
    for model in OFFICIAL_GP2_MODELS:
        assert model in model_names()
        row = reference_row("official", model)
        assert set(row.values) == {"nyu", "tum", "sintel", "diw", "eth3d"}
    b5 = reference_row("official", "b5_lrn")
    assert b5.values["eth3d"] == pytest.approx(0.154) and b5.values["diw"] == pytest.approx(0.1256)
    assert b5.values["nyu"] == pytest.approx(0.1064) and b5.alignment is Alignment.SCALE
    assert reference_row("official", "lite0_lrn").values["eth3d"] == pytest.approx(0.177)
    assert reference_row("official", "tiny_lrn") is None
    with pytest.raises(KeyError, match="official"):
        reference_row("paper", "b5_lrn")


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
