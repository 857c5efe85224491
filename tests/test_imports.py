"""The package's import graph has no cycle (issue 34): a module's imports, ``TYPE_CHECKING`` blocks included, never
lead back to it, so every module can be read (and imported) from the bottom of the stack up."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "rslos3d"


def module_names() -> dict[str, Path]:
    """Dotted name -> file of every module of the package (a package by its ``__init__``)."""
    names = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        names[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return names


def import_graph(names: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> the package's modules it imports at its top level or under ``if`` (``TYPE_CHECKING``); importing
    ``a.b`` from outside package ``a`` imports ``a`` too."""
    graph: dict[str, set[str]] = {}
    for name, path in names.items():
        package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        found: set[str] = set()
        for node in ast.parse(path.read_text()).body:
            for statement in (node.body if isinstance(node, ast.If) else [node]):
                if isinstance(statement, ast.ImportFrom):
                    if statement.level:
                        base = package.split(".")[:len(package.split(".")) - (statement.level - 1)]
                        target = ".".join(base + ([statement.module] if statement.module else []))
                    else:
                        target = statement.module or ""
                    found |= {t for t in [target] + [f"{target}.{a.name}" for a in statement.names] if t in names}
                elif isinstance(statement, ast.Import):
                    found |= {a.name for a in statement.names if a.name in names}
        for target in list(found):
            parts = target.split(".")
            for end in range(1, len(parts)):
                parent = ".".join(parts[:end])
                if parent in names and not name.startswith(parent + "."):
                    found.add(parent)
        graph[name] = found - {name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The cycles depth-first search meets (empty: the graph is acyclic)."""
    state: dict[str, int] = {}
    found: list[list[str]] = []

    def visit(module: str, stack: list[str]) -> None:
        state[module] = 1
        stack.append(module)
        for target in sorted(graph.get(module, ())):
            if state.get(target) == 1:
                found.append(stack[stack.index(target):] + [target])
            elif target not in state:
                visit(target, stack)
        stack.pop()
        state[module] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [])
    return found


def test_the_package_has_no_import_cycle():
    names = module_names()
    assert {"rslos3d.relabel", "rslos3d.object_model", "rslos3d.pipeline.run"} <= set(names)
    assert cycles(import_graph(names)) == []


def test_the_cycle_finder_finds_a_cycle_through_type_checking(tmp_path):
    """What the check above would miss if it read only plain imports: a cycle closed under ``TYPE_CHECKING``."""
    (tmp_path / "a.py").write_text("from b import x\n")
    (tmp_path / "b.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from a import y\n")
    graph = import_graph({"a": tmp_path / "a.py", "b": tmp_path / "b.py"})
    assert graph == {"a": {"b"}, "b": {"a"}}
    assert cycles(graph) == [["a", "b", "a"]]
