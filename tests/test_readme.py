"""The README holds: its losses example runs and prints what the README says it prints, and
the page stays a newcomer's read (at most 300 lines, "Train" within the first 120)."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text(encoding="utf-8")


def section(text: str, title: str) -> str:
    """The body of the ``## title`` section, up to the next ``## `` heading."""
    start = text.index(f"## {title}\n")
    end = text.find("\n## ", start + 1)
    return text[start : end if end >= 0 else len(text)]


def test_the_losses_example_prints_what_the_readme_says():
    body = section(README, "Use the losses in your own model")
    code = re.search(r"```python\n(.*?)```", body, re.S).group(1)
    promised = re.search(r"It prints `(.*?)`\.", body, re.S).group(1)
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        exec(compile(code, "README.md", "exec"), {})
    assert " ".join(printed.getvalue().split()) == " ".join(promised.split())


def test_the_readme_is_short_and_reaches_train_early():
    lines = README.splitlines()
    assert len(lines) <= 300, f"README.md has {len(lines)} lines"
    assert lines.index("## Train") < 120
