"""docs/design.md §8 names every module of gp2/ in its folder's line, and only modules that
exist: the layout section cannot drift from the tree."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def documented_layout(text: str) -> dict[str, set[str]]:
    """``{folder: {module file names}}`` from the first code block of the Layout section."""
    section = text.split("## 8. Layout", 1)[1]
    block = section.split("```", 2)[1]
    layout: dict[str, set[str]] = {}
    folder = None
    for line in block.splitlines():
        head = re.match(r"(gp2/\S*)\s", line + " ")
        if head:
            folder = head.group(1)
            layout[folder] = set()
        if folder is not None:
            layout[folder] |= set(re.findall(r"\b[\w]+\.py\b", line))
    return layout


def actual_layout(root: Path) -> dict[str, set[str]]:
    layout = {}
    for init in sorted((root / "gp2").rglob("__init__.py")):
        folder = init.parent
        name = folder.relative_to(root).as_posix() + "/"
        layout[name] = {p.name for p in folder.glob("*.py") if p.name != "__init__.py"}
    return layout


def test_the_design_layout_names_every_module_and_only_modules_that_exist():
    documented = documented_layout((REPO / "docs" / "design.md").read_text())
    actual = actual_layout(REPO)
    assert sorted(documented) == sorted(actual), "folders: documented vs gp2/"
    for folder, modules in actual.items():
        assert documented[folder] == modules, (
            f"{folder}: undocumented {sorted(modules - documented[folder])}, "
            f"documented but absent {sorted(documented[folder] - modules)}"
        )


def test_the_layout_check_sees_a_missing_and_an_invented_module():
    text = (REPO / "docs" / "design.md").read_text()
    documented = documented_layout(text.replace(" runlock.py", " runlocks.py"))
    assert "runlock.py" not in documented["gp2/engine/"]
    assert "runlocks.py" in documented["gp2/engine/"]
    assert documented_layout(text) == actual_layout(REPO)
