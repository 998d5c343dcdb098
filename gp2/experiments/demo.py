"""The demo experiment of ``scripts/train.py``: a run plus baselines that differ only in the loss,
and a table comparing them on the eval sets (docs/design.md §7).

Its settings live in the config's ``demo:`` section, which the core config keeps opaque and
:func:`demo_config` validates here, as strictly as the core sections.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from gp2.config import Config, section_from_dict, with_overrides
from gp2.engine.trainer import Trainer
from gp2.structures import Alignment

# (alignment, metric) columns of the table; the scale-and-shift delta1 always follows them.
DEFAULT_COLUMNS = ((Alignment.SCALE, "delta1_err"), (Alignment.SCALE, "rel"))


@dataclasses.dataclass(frozen=True, kw_only=True)
class DemoConfig:
    """Extra runs that ``scripts/train.py`` trains the same way, for a side-by-side table."""

    compare: tuple[str, ...] = ()
    """Loss names; each trains a baseline in run_dir/<loss> with only the loss changed."""


def demo_config(cfg: Config) -> DemoConfig:
    """``cfg.demo`` validated (an unknown key or a wrong type is a ``ConfigError``)."""
    return section_from_dict(cfg.demo, DemoConfig, "demo")


def run_experiment(cfg: Config) -> dict[str, dict[str, Any]]:
    """Train ``cfg`` and every ``demo.compare`` baseline (same everything but the loss, in
    ``run_dir/<loss>``); returns ``{run label: fit summary}``."""
    demo = demo_config(cfg)
    results = {cfg.loss.name: Trainer(cfg).fit()}
    for loss_name in demo.compare:
        if results[cfg.loss.name]["interrupted"]:
            break
        baseline = with_overrides(
            cfg,
            [
                f"loss.name={loss_name}",
                "loss.options={}",
                f"train.run_dir={Path(cfg.train.run_dir) / loss_name}",
                "demo.compare=[]",
            ],
        )
        results[loss_name] = Trainer(baseline).fit()
    return results


def format_results(
    results: dict[str, dict[str, Any]],
    columns: tuple[tuple[Alignment, str], ...] = DEFAULT_COLUMNS,
) -> str:
    """A small table: one row per run and eval set. Scale-only columns measure geometry up to
    scale; the scale-and-shift (in disparity) delta1 beside them measures structure alone, so the
    gap between the two is what the unknown disparity shift costs."""
    columns = tuple(columns) + ((Alignment.SCALE_SHIFT, "delta1_err"),)
    lines = [
        "lower is better; scale = scale-only alignment (geometry up to scale), scale_shift = "
        "scale and shift in disparity (structure only):"
    ]
    titles = "".join(f"{alignment.value + ' ' + metric:>23}" for alignment, metric in columns)
    lines.append(f"{'run':<14}{'eval set':<18}{'steps':>7}" + titles)
    for label, summary in results.items():
        for set_name, result in summary["metrics"].items():
            cells = "".join(
                f"{result.get(alignment, {}).get(metric, float('nan')):>23.4f}"
                for alignment, metric in columns
            )
            lines.append(f"{label:<14}{set_name:<18}{summary['step']:>7}" + cells)
    return "\n".join(lines)
