"""No import cycle anywhere in the project (issues 25 and 35), and the structure's limits.

The graph is read from the source with ``ast``: one node per module of ``verifier``, ``trainer``, ``api`` and
``platoon`` (a package's ``__init__`` is the package's node), one edge per import of another project module.
Function-level and ``TYPE_CHECKING`` imports count as much as module-level ones: a lazy import only moves
the moment a dependency is loaded, it does not remove it, and a cycle hidden in a function (``trainer.run.loop``'s
forms, issue 35) is still two modules that cannot be understood, tested or moved one without the other.
(Lazy imports of torch, onnx or ray are of other projects and not in the graph.)
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("verifier", "trainer", "api", "platoon")
MAX_LINES = 400
MAX_MODULES = 15


def module_name(root: Path, path: Path) -> str:
    """``root/a/b/c.py`` -> ``a.b.c``; ``root/a/b/__init__.py`` -> ``a.b``."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(root: Path, packages: tuple[str, ...]) -> dict[str, set[str]]:
    """``{module: the project modules it imports}`` for every ``.py`` below ``root/<package>``."""
    paths = {module_name(root, p): p for pkg in packages for p in sorted((root / pkg).rglob("*.py"))}
    graph: dict[str, set[str]] = {}
    for name, path in paths.items():
        is_package = path.name == "__init__.py"
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # relative: from the module's package, one level up per further dot
                    anchor = name.split(".") if is_package else name.split(".")[:-1]
                    anchor = anchor[: len(anchor) - node.level + 1]
                    base = ".".join([*anchor, *([base] if base else [])])
                # ``from a.b import c``: the module a.b.c if there is one, else a.b (c is a name in it)
                deps.update(f"{base}.{a.name}" if f"{base}.{a.name}" in paths else base for a in node.names)
        graph[name] = {d for d in deps if d in paths} - {name}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle (``[a, b, ..., a]``) of ``graph``, or None (depth-first search, colours)."""
    state: dict[str, int] = {}  # 1: on the stack, 2: done
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for dep in sorted(graph.get(node, ())):
            if state.get(dep) == 1:
                return [*stack[stack.index(dep):], dep]
            if dep not in state and (found := visit(dep)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for name in sorted(graph):
        if name not in state and (found := visit(name)):
            return found
    return None


def test_no_import_cycle_in_the_project() -> None:
    graph = import_graph(ROOT, PACKAGES)
    assert len(graph) > 100 and "trainer.run.loop" in graph and graph["trainer.run.loop"]  # the graph was read
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def _package(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    return tmp_path


def test_a_cycle_through_a_function_level_import_is_found(tmp_path: Path) -> None:
    root = _package(tmp_path, {
        "pkgx/__init__.py": "",
        "pkgx/loop.py": "from pkgx.shared import Episode\n\ndef build():\n    from pkgx.form import Form\n",
        "pkgx/form.py": "from pkgx.loop import Episode\n",
        "pkgx/shared.py": "import json\nEpisode = 1\n",
    })
    graph = import_graph(root, ("pkgx",))
    assert graph["pkgx.loop"] == {"pkgx.shared", "pkgx.form"} and graph["pkgx.shared"] == set()
    assert find_cycle(graph) == ["pkgx.form", "pkgx.loop", "pkgx.form"]
    # the fix of issue 35: the shared type below both, and the cycle is gone
    (root / "pkgx/form.py").write_text("from pkgx.shared import Episode\n")
    assert find_cycle(import_graph(root, ("pkgx",))) is None


def test_relative_and_package_imports_are_edges(tmp_path: Path) -> None:
    root = _package(tmp_path, {
        "pkgy/__init__.py": "from pkgy import b\n",
        "pkgy/a.py": "from . import b\nfrom .sub import c\n",
        "pkgy/b.py": "",
        "pkgy/sub/__init__.py": "",
        "pkgy/sub/c.py": "from .. import a\n",
    })
    graph = import_graph(root, ("pkgy",))
    assert graph["pkgy"] == {"pkgy.b"} and graph["pkgy.a"] == {"pkgy.b", "pkgy.sub.c"}
    assert graph["pkgy.sub.c"] == {"pkgy.a"}
    assert find_cycle(graph) == ["pkgy.a", "pkgy.sub.c", "pkgy.a"]


def test_no_module_over_400_lines() -> None:
    long = [f"{p.relative_to(ROOT)}: {n}" for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))
            if (n := len(p.read_text().splitlines())) > MAX_LINES]
    assert not long, f"over {MAX_LINES} lines: {long}"


@pytest.mark.parametrize("package", ["api", "trainer", "verifier"])
def test_no_folder_over_15_modules(package: str) -> None:
    folders = {p.parent for p in (ROOT / package).rglob("*.py")}
    assert len(folders) > 1, f"{package}/ has no subpackage"
    wide = {str(f.relative_to(ROOT)): n for f in folders
            if (n := len([p for p in f.glob("*.py") if p.name not in ("__init__.py", "__main__.py")])) > MAX_MODULES}
    assert not wide, f"folders of more than {MAX_MODULES} modules: {wide}"
