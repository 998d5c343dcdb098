"""Markdown tables, their cell formats and the registry of the docs' generated tables.

On the ground floor (it imports nothing else of gp2 but the registry), so that evaluation, the
experiments and the benchmarks render with one table writer. A renderer ``render(results_dir)
-> markdown`` registers in :data:`TABLES` beside the code that writes its JSON;
:func:`gp2.experiments.doc_tables.fill_tables` fills the docs' marked blocks from them.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from gp2.registry import Registry

TABLES: Registry[Callable[[Path], str]] = Registry("doc table")
"""name -> ``render(results_dir) -> markdown``."""


def doc_files(root: Path) -> list[Path]:
    """The documents whose tables are generated: ``README.md`` and every ``docs/*.md``."""
    return [Path(root) / "README.md", *sorted((Path(root) / "docs").glob("*.md"))]


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A GitHub markdown table of text cells, ending in a newline."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in rows]) + "\n"


def load_results(results_dir: Path, name: str) -> Any:
    """``results_dir/name``, with a one-line error naming it when it is missing."""
    path = Path(results_dir) / name
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such result file (rerun the experiment behind it)")
    return json.loads(path.read_text(encoding="utf-8"))


def fmt(value: float | None, digits: int = 3) -> str:
    """A number for a table cell; a missing or NaN value shows as an en dash."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    return f"{value:.{digits}f}"


def fmt_stats(stats: Mapping[str, Any] | None, digits: int = 3) -> str:
    """``mean ± std`` of a seed summary ``{"mean", "std", "n"}``."""
    if not stats or stats.get("mean") is None:
        return "–"
    return f"{fmt(stats['mean'], digits)} ± {fmt(stats['std'], digits)}"


def fmt_machine(machine: Any) -> str:
    """A machine record (``gp2.bench.machine.machine``) in a few words; text as it is."""
    if isinstance(machine, str):
        return machine
    gpu = f", {machine['gpu']}" if machine.get("gpu") else ", no GPU"
    return f"{machine['cpu_count']}-core {machine['cpu']} ({machine['torch_cpu_capability']}){gpu}"


def fmt_loadavg(value: Any) -> str:
    """A load average (``[1, 5, 15 min]`` or text) as ``a/b/c``; missing as an en dash."""
    if value is None:
        return "–"
    return value if isinstance(value, str) else "/".join(str(v) for v in value)
