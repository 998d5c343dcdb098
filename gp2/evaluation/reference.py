"""Published numbers to compare a run with: the official GP² README's table, as data.

Source: the README of the official GP² release, SamsungLabs/geometry-preserving-de
(https://github.com/SamsungLabs/geometry-preserving-de, "Model zoo" table): for each released
model NYU and TUM δ>1.25 error (%), Sintel and ETH3D relative error, DIW WHDR (%). Its
``eval.py`` prints them as the UTS numbers (log-space median alignment = gp2's ``scale``);
here they are stored in gp2's units (fractions, the headline metric of each protocol).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from gp2.evaluation.protocols import get_protocol
from gp2.evaluation.report import scored_of_official
from gp2.structures import Alignment

OFFICIAL_README = "SamsungLabs/geometry-preserving-de README, model zoo table"
# Columns of the README's table, in its order, and the factor from its unit to gp2's.
_COLUMNS = (("nyu", 0.01), ("tum", 0.01), ("sintel", 1.0), ("diw", 0.01), ("eth3d", 1.0))
_README_ROWS = {
    "mn_lrn": (14.64, 15.13, 0.360, 15.02, 0.191),
    "lite0_lrn": (14.15, 14.41, 0.354, 14.59, 0.177),
    "b0_lrn": (13.84, 15.95, 0.330, 13.15, 0.168),
    "b1_lrn": (12.80, 15.03, 0.315, 12.71, 0.179),
    "b2_lrn": (13.04, 15.36, 0.304, 13.06, 0.168),
    "b3_lrn": (12.35, 14.38, 0.343, 12.95, 0.176),
    "b4_lrn": (11.92, 13.55, 0.346, 12.81, 0.164),
    "b5_lrn": (10.64, 13.05, 0.328, 12.56, 0.154),
}


@dataclass(frozen=True)
class Reference:
    """A published row: ``values[dataset]`` of the protocol's headline metric, under
    ``alignment``, for the gp2 preset ``model``; ``source`` says where it was published."""

    model: str
    values: Mapping[str, float]
    alignment: Alignment
    source: str


REFERENCES: dict[str, dict[str, Reference]] = {
    "official": {
        model: Reference(
            model,
            {name: value * factor for (name, factor), value in zip(_COLUMNS, row)},
            Alignment.SCALE,
            OFFICIAL_README,
        )
        for model, row in _README_ROWS.items()
    }
}


def reference_row(source: str, model: str) -> Reference | None:
    """The published row of ``model`` in ``source`` (``"official"``), None if it has none;
    ``KeyError`` for an unknown source."""
    if source not in REFERENCES:
        raise KeyError(f"unknown reference {source!r}; known: {', '.join(REFERENCES)}")
    return REFERENCES[source].get(model)


def comparison(reference: Reference, results: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """The reference beside ``results`` (``{dataset: result}``, as summary.json holds them), as
    data: for each dataset both have, its headline metric, gp2's value under the reference's
    alignment, the published one, the difference (gp2 minus published; None without a value of
    gp2's) and ``partial`` (why the split was scored partially, else None)."""
    rows = {}
    for dataset, result in results.items():
        if dataset not in reference.values:
            continue
        metric = result.get("headline") or get_protocol(dataset).headline
        ours = result.get(reference.alignment.value, {}).get(metric)
        published = reference.values[dataset]
        rows[dataset] = {
            "metric": metric,
            "gp2": ours,
            "published": published,
            "diff": None if ours is None else ours - published,
            "partial": result.get("partial"),
        }
    return {
        "model": reference.model,
        "source": reference.source,
        "alignment": reference.alignment.value,
        "datasets": rows,
    }


def compare_lines(reference: Reference, results: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """One line per dataset of ``results`` (``{dataset: result}``) the reference has: its
    headline metric, gp2's value under the reference's alignment, the published one and the
    difference (gp2 minus published), marked when the split was scored partially."""
    compared = comparison(reference, results)
    lines = [f"reference: {reference.model} from {reference.source} ({reference.alignment.value})"]
    for dataset, row in compared["datasets"].items():
        shown = "–" if row["gp2"] is None else f"{row['gp2']:.4f}"
        diff = "–" if row["diff"] is None else f"{row['diff']:+.4f}"
        line = (
            f"  {dataset:8s} {row['metric']:10s} gp2 {shown}  official {row['published']:.4f}  "
            f"diff {diff}"
        )
        if row["partial"]:
            line += f"  (partial split: {scored_of_official(results[dataset])})"
        lines.append(line)
    return lines


def partial_compared(reference: Reference, partial: Mapping[str, str | None]) -> list[str]:
    """The datasets the reference has whose split is scored partially (``partial``: dataset ->
    why, or None), in the order given."""
    return [name for name, why in partial.items() if why and name in reference.values]
