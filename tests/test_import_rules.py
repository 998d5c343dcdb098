"""The layering of gp2 (docs/design.md §8), read from the source with ``ast``, never imported.

- The library never imports ``scripts/``: scripts are thin command lines over the library.
- Every room (a top-level module or package of gp2) sits on a floor of :data:`FLOORS`, and
  imports only rooms on lower floors: no arrow runs back up or sideways. So the core (data,
  losses, models, evaluation) never imports the training engine, the benchmarks or the
  experiments, and a researcher can take a loss or an adapter without the trainer.
- No module imports, through any chain, a module that imports it back: no circle.

Every ``import`` statement counts, at module top or inside a function.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "gp2"
# Lowest first; rooms on one floor do not import each other.
FLOORS: tuple[tuple[str, ...], ...] = (
    ("errors",),
    ("registry", "structures", "fileio", "paths", "provenance", "geometry", "cli"),
    ("tables",),
    ("config",),
    ("data", "losses", "models"),
    ("evaluation",),
    ("engine", "predict"),
    ("bench",),
    ("experiments",),
)
FLOOR = {room: level for level, rooms in enumerate(FLOORS) for room in rooms}
# Violations other branches are removing; each must still fail here (strict xfail).
KNOWN_VIOLATIONS: dict[str, str] = {}


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(source: str, name: str, is_package: bool = False) -> set[str]:
    """Absolute names of every module the source of module ``name`` imports (relative imports
    resolved against its package)."""
    package = name if is_package else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                anchor = parts[: len(parts) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)
    return found


def imports_of(path: Path) -> set[str]:
    return imported_modules(path.read_text(), module_name(path), path.name == "__init__.py")


def within(module: str, packages: tuple[str, ...]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in packages)


MODULES = sorted(PACKAGE.rglob("*.py"))


def _case(path: Path):
    name = module_name(path)
    if name in KNOWN_VIOLATIONS:
        mark = pytest.mark.xfail(strict=True, reason=KNOWN_VIOLATIONS[name])
        return pytest.param(path, id=name, marks=mark)
    return pytest.param(path, id=name)


def test_the_scan_sees_the_package_and_resolves_relative_imports():
    assert len(MODULES) > 40 and all(within(module_name(p), ("gp2",)) for p in MODULES)
    assert module_name(PACKAGE / "data" / "adapters" / "nyu.py") == "gp2.data.adapters.nyu"
    assert module_name(PACKAGE / "data" / "__init__.py") == "gp2.data"
    source = "from ..mixture import a\nfrom . import b\nimport scripts.train\n"
    found = imported_modules(source, "gp2.data.adapters.x")
    assert {"gp2.data.mixture", "gp2.data.adapters.b", "scripts.train"} <= found
    assert "gp2.engine.trainer" in imported_modules(
        "from ..engine import trainer", "gp2.data", True
    )


@pytest.mark.parametrize("path", [_case(p) for p in MODULES])
def test_no_library_module_imports_scripts(path):
    bad = sorted(m for m in imports_of(path) if within(m, ("scripts",)))
    assert not bad, f"{module_name(path)} imports {bad}; move that code into gp2/"


def room(module: str) -> str:
    """``gp2.data.adapters.nyu`` -> ``data``; ``gp2.errors`` -> ``errors``."""
    return module.split(".")[1] if module.count(".") else module


def test_every_room_has_a_floor():
    rooms = {room(module_name(p)) for p in MODULES if module_name(p) != "gp2"}
    assert rooms == set(FLOOR), f"add {sorted(rooms - set(FLOOR))} to FLOORS, or remove "
    f"{sorted(set(FLOOR) - rooms)}"


@pytest.mark.parametrize("path", [_case(p) for p in MODULES if module_name(p) != "gp2"])
def test_a_room_imports_only_rooms_on_lower_floors(path):
    own = room(module_name(path))
    targets = {room(m) for m in imports_of(path) if within(m, ("gp2",)) and m != "gp2"}
    bad = sorted(t for t in targets - {own} if FLOOR.get(t, -1) >= FLOOR[own])
    assert not bad, f"{module_name(path)} ({own}, floor {FLOOR[own]}) imports {bad}"


def _module_graph() -> dict[str, set[str]]:
    """``{module: the gp2 modules it imports}``. ``from package import submodule`` depends on
    the submodule only: the package's ``__init__`` is being imported already, as for any
    submodule."""
    names = {module_name(p) for p in MODULES}
    graph = {}
    for path in MODULES:
        found = imports_of(path)
        packages = {m for m in found if any(other.startswith(m + ".") for other in found)}
        kept = {m for m in found if m in names and m not in packages}
        kept |= {m for m in packages if m in names and not _only_submodules(path, m, names)}
        graph[module_name(path)] = kept - {module_name(path)}
    return graph


def _only_submodules(path: Path, package: str, names: set[str]) -> bool:
    """Every ``from package import ...`` of the file names submodules of ``package``."""
    imported = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import) and any(a.name == package for a in node.names):
            return False
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module == package:
            imported += [f"{package}.{alias.name}" for alias in node.names]
    return all(name in names for name in imported)


def test_no_module_imports_a_module_that_imports_it_back():
    graph = _module_graph()
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(node: str, path: list[str]) -> list[str] | None:
        state[node] = 1
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return path[path.index(nxt) :] + [nxt] if nxt in path else [node, nxt]
            if nxt not in state and (cycle := visit(nxt, [*path, nxt])):
                return cycle
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state and (cycle := visit(start, [start])):
            pytest.fail("import circle: " + " -> ".join(cycle))


def test_the_circle_check_finds_a_planted_circle(monkeypatch):
    graph = {"gp2.a": {"gp2.b"}, "gp2.b": {"gp2.c"}, "gp2.c": {"gp2.a"}}
    monkeypatch.setattr(sys.modules[__name__], "_module_graph", lambda: graph)
    with pytest.raises(pytest.fail.Exception, match=r"gp2.a -> gp2.b -> gp2.c -> gp2.a"):
        test_no_module_imports_a_module_that_imports_it_back()
