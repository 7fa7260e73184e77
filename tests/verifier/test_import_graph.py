"""Issue 25: the verifier's modules import one another without cycles (module-level, function-local and
``TYPE_CHECKING`` imports alike), read from the source with ``ast``."""

from __future__ import annotations

import ast
from pathlib import Path

VERIFIER = Path(__file__).resolve().parents[2] / "verifier"


def _graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for path in VERIFIER.glob("*.py"):
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            names = [node.module] if isinstance(node, ast.ImportFrom) and node.module else (
                [a.name for a in node.names] if isinstance(node, ast.Import) else [])
            deps.update(n.split(".")[1] for n in names if n.startswith("verifier."))
        graph[path.stem] = deps - {path.stem}
    return graph


def test_no_import_cycles() -> None:
    graph = _graph()
    state: dict[str, int] = {}  # 1: on the stack, 2: done

    def visit(node: str, stack: list[str]) -> None:
        state[node] = 1
        for dep in sorted(graph.get(node, ())):
            if dep not in graph:
                continue
            assert state.get(dep) != 1, " -> ".join([*stack[stack.index(dep):], dep])
            if dep not in state:
                visit(dep, [*stack, dep])
        state[node] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name, [name])
