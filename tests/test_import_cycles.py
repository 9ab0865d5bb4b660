"""No import cycle among the project's modules (agents, analytic, fence_env, fence_patrol).

The imports are read from the source with :mod:`ast` (nothing is imported): every ``import``
and ``from ... import`` statement, at module level or inside a function (a deferred import
still ties the two modules together), except those under ``if TYPE_CHECKING:`` (annotations
only, never run). ``from package import name`` is an import of ``package.name`` where that is a
module, else of ``package``; importing a module also runs its packages' ``__init__`` (which
import their own submodules), so a module depends on the packages above the module it
imports, except on its own packages (Python runs those first whatever the module imports).
A cycle is a strongly connected component of more than one module.
"""

from __future__ import annotations

import ast
import functools
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("agents", "analytic", "fence_env", "fence_patrol")


def _modules() -> dict[str, Path]:
    """Every module of the project's packages by dotted name (a package by its own name)."""
    found: dict[str, Path] = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = path
    return found


def _type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or \
        (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(tree: ast.AST) -> Iterator[ast.Import | ast.ImportFrom]:
    """The import statements of ``tree``, skipping the bodies of ``if TYPE_CHECKING:``."""
    for node in ast.iter_child_nodes(tree):
        # of ``if TYPE_CHECKING: ... else: ...`` only the else branch runs
        kept = node.orelse if isinstance(node, ast.If) and _type_checking(node.test) else [node]
        for child in kept:
            if isinstance(child, ast.Import | ast.ImportFrom):
                yield child
            yield from _imports(child)


def _ancestors(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


@functools.cache  # one parse of the project for every test here (read-only by the tests)
def import_graph() -> dict[str, set[str]]:
    """Module -> the project modules its imports run (see the module docstring)."""
    modules = _modules()
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        is_package = path.name == "__init__.py"
        package = name if is_package else name.rpartition(".")[0]
        targets: set[str] = set()
        for node in _imports(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets.update(alias.name for alias in node.names)
                continue
            base = node.module or ""
            if node.level:  # relative: from the importer's package up
                anchor = package.split(".")
                anchor = anchor[:len(anchor) - (node.level - 1)]
                base = ".".join([*anchor, *([base] if base else [])])
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                targets.add(sub if sub in modules else base)
        own = set(_ancestors(name)) | ({name} if is_package else set())
        for target in targets:
            if target not in modules:
                continue  # another distribution's module
            graph[name].update(m for m in [*_ancestors(target), target]
                               if m in modules and m not in own and m != name)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = 0

    def visit(start: str) -> None:  # iterative: no recursion limit on long chains
        nonlocal counter
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    if len(component) > 1:
                        found.append(sorted(component))
            elif child not in index:
                index[child] = low[child] = counter
                counter += 1
                stack.append(child)
                on_stack.add(child)
                work.append((child, iter(sorted(graph[child]))))
            elif child in on_stack:
                low[node] = min(low[node], index[child])

    for name in sorted(graph):
        if name not in index:
            visit(name)
    return sorted(found)


def test_the_cycle_finder_sees_a_cycle_and_its_rules() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert cycles(graph) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []
    tree = ast.parse("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import x\n"
                     "else:\n    import y\ndef f():\n    import z\n")
    names = sorted(alias.name for node in _imports(tree) for alias in node.names)
    assert names == ["TYPE_CHECKING", "y", "z"]  # annotations only: not an import that runs


def test_the_graph_reads_the_project() -> None:
    graph = import_graph()
    assert "agents.training.patrol" in graph and "fence_env" in graph
    # patrol imports the registry; the registry imports no trainer; what reads a run
    # folder's settings reads them below the command line
    assert "agents.training.registry" in graph["agents.training.patrol"]
    assert "agents.training.settings" in graph["agents.runs"]
    assert "agents.training.patrol" not in graph["agents.runs"] | graph["agents.training.marl"]
    assert not {"agents.training.patrol", "agents.training.marl"} & \
        graph["agents.training.registry"]


@pytest.mark.parametrize("package", PACKAGES)
def test_no_import_cycle(package: str) -> None:
    found = [c for c in cycles(import_graph())
             if any(m == package or m.startswith(package + ".") for m in c)]
    assert found == [], f"import cycles through {package}: {found}"
