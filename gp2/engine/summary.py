"""What ``scripts/train.py`` prints when training ends: per run, where it is and how far it got,
then one line per eval set and metric section (``metric value`` pairs, as validated)."""

from __future__ import annotations

from typing import Any


def format_summary(results: dict[str, dict[str, Any]]) -> str:
    """``{run label: Trainer.fit summary}`` as text, one block per run."""
    lines = []
    for label, summary in results.items():
        state = "interrupted" if summary.get("interrupted") else "finished"
        seconds = summary.get("seconds")
        took = f" in {seconds / 60:.1f} min" if seconds is not None else ""
        lines.append(
            f"{label}: {state} at step {summary['step']} of {summary.get('max_steps', '?')}"
            f"{took}; {summary['run_dir']}/results.json, checkpoint {summary.get('checkpoint')}"
        )
        for set_name, result in (summary.get("metrics") or {}).items():
            for section, values in result.items():
                if isinstance(values, dict):
                    cells = "".join(f"  {m} {_number(v)}" for m, v in values.items())
                    lines.append(f"  {set_name:<17}{section:<16}{cells}")
    return "\n".join(lines)


def _number(value: Any) -> str:
    return "n/a" if value is None else f"{float(value):.4f}"
