"""The numeric core's imports: no cycle among analytic's modules, nothing from above it.

Every import is read from the source (function-level ones too, which a run may never reach),
and ``from analytic import x`` counts as an import of the package itself: its ``__init__``
imports every module, so a submodule that goes through it closes a cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import analytic

PACKAGE = Path(analytic.__file__).parent
#: the packages above the numeric core (it may import none of them)
ABOVE = ("agents", "fence_env", "fence_patrol", "train")


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """The modules a file imports (absolute imports; ``from a import b`` is an import of a)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
        elif isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
    return out


def _graph() -> dict[str, set[str]]:
    files = {_module_name(p): p for p in PACKAGE.glob("*.py")}
    return {name: {m for m in _imports(path) if m in files and m != name}
            for name, path in files.items()}


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` (as a path that returns to its first node), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return [*path[path.index(nxt):], nxt]
            if nxt not in state and (found := visit(nxt)) is not None:
                return found
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)) is not None:
            return found
    return None


def test_analytic_has_no_import_cycle() -> None:
    graph = _graph()
    assert "analytic.team" in graph and "analytic.joint" in graph["analytic.team"]
    assert _cycle(graph) is None, " -> ".join(_cycle(graph) or [])


def test_the_cycle_check_sees_a_cycle() -> None:
    # the package's own __init__ imports team; a team that imported the package would close it
    graph = _graph()
    graph["analytic.team"] = graph["analytic.team"] | {"analytic"}
    assert _cycle(graph) is not None


def test_submodules_import_siblings_and_nothing_above() -> None:
    for path in PACKAGE.glob("*.py"):
        imported = _imports(path)
        if path.name != "__init__.py":
            assert "analytic" not in imported, f"{path.name} imports the package analytic"
        above = sorted(m for m in imported if m.split(".")[0] in ABOVE)
        assert not above, f"{path.name} imports {above} from above the numeric core"
