"""The layering of gp2 (docs/design.md §8), read from the source with ``ast``, never imported.

- The library never imports ``scripts/``: scripts are thin command lines over the library.
- The core (losses, models, data, geometry, evaluation, structures, fileio, registry, tables)
  never imports the training engine, the experiment runners or the benchmarks, so a researcher
  can take a loss or an adapter without the trainer.
- The benchmarks (``gp2.bench``) sit above the core and the engine and import no experiment
  (the docs' table filler in ``gp2.experiments.doc_tables`` imports them, not the reverse).

Every ``import`` statement counts, at module top or inside a function.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "gp2"
CORE = ("gp2.losses", "gp2.models", "gp2.data", "gp2.geometry", "gp2.evaluation",
        "gp2.structures", "gp2.fileio", "gp2.registry", "gp2.tables")  # fmt: skip
UPPER = ("gp2.engine", "gp2.experiments", "gp2.bench")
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


@pytest.mark.parametrize("path", [_case(p) for p in MODULES if within(module_name(p), CORE)])
def test_core_modules_do_not_import_the_engine_or_the_experiments(path):
    bad = sorted(m for m in imports_of(path) if within(m, UPPER))
    assert not bad, f"{module_name(path)} (core) imports {bad}"


@pytest.mark.parametrize(
    "path", [_case(p) for p in MODULES if within(module_name(p), ("gp2.bench",))]
)
def test_the_benchmarks_do_not_import_the_experiments(path):
    bad = sorted(m for m in imports_of(path) if within(m, ("gp2.experiments",)))
    assert not bad, f"{module_name(path)} (a benchmark) imports {bad}"
