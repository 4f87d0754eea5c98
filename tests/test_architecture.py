"""The README's development section states the import order of dataforge's modules; these tests hold the code
to it: every module and package is listed, each imports only modules in groups to its left, none imports
itself back through another (no cycles, deferred imports counted)."""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "dataforge"
FOUNDATION = {"errors", "geometry"}  # imported by every stage, so stated apart from the chain


def unit_of(path: Path) -> str:
    """The README's name for the module or package that ``path`` belongs to: ``recipe``, ``render/``."""
    top = path.relative_to(PACKAGE).parts[0]
    return f"{top}/" if (PACKAGE / top).is_dir() else top.removesuffix(".py")


def module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(path: Path, modules: dict[str, Path]) -> set[str]:
    """Every dataforge module that ``path`` imports anywhere in it, relative imports resolved."""
    name = module_name(path)
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else []
            target = ".".join(base + ([node.module] if node.module else [])) if node.level else node.module
            found.update(t for t in [target] + [f"{target}.{a.name}" for a in node.names] if t in modules)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name in modules)
    return found


def unit_imports() -> dict[str, set[str]]:
    """README unit -> the other units it imports (the package's own __init__ left out: it re-exports lazily)."""
    modules = {module_name(f): f for f in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for path in modules.values():
        if path.parent == PACKAGE and path.name == "__init__.py":
            continue
        unit = unit_of(path)
        targets = {unit_of(modules[t]) for t in imported_modules(path, modules) if t != "dataforge"}
        graph.setdefault(unit, set()).update(targets - {unit})
    return graph


def readme_chain() -> list[list[str]]:
    """The groups of the README's import chain, left to right."""
    text = (REPO / "README.md").read_text()
    block = re.search(r"holds the code to this chain\):\n\n```\n(.*?)```", text, re.S)
    assert block, "README.md: the development section's import chain is missing"
    return [[name.strip() for name in group.split(",")] for group in block.group(1).split("->")]


def test_the_readme_lists_every_module_and_package_once():
    listed = [name for group in readme_chain() for name in group]
    assert len(listed) == len(set(listed))
    assert set(listed) | FOUNDATION == set(unit_imports())


def test_each_module_imports_only_modules_to_its_left_in_the_readme():
    position = {name: i for i, group in enumerate(readme_chain()) for name in group}
    wrong = [f"{unit} imports {target}" for unit, targets in sorted(unit_imports().items()) for target in targets
             if target not in FOUNDATION and (unit in FOUNDATION or position[target] >= position[unit])]
    assert wrong == []


@pytest.mark.parametrize("unit", sorted(FOUNDATION))
def test_the_foundation_imports_nothing_of_dataforge(unit):
    assert unit_imports()[unit] == set()


def test_the_readme_says_the_job_of_every_module_and_package():
    text = (REPO / "README.md").read_text()
    table = text.split("One module per concept, each with one job:", 1)[1].split("\n\n", 2)[1]
    described = {name for line in table.splitlines() for name in re.findall(r"`([\w/]+)`", line.split("|")[1])}
    assert set(unit_imports()) - described == set()
