"""Move a package's flat modules into subpackages and rewrite every reference to them (issue 35).

    python tools/restructure.py [--package verifier|trainer|api|all ...] [--dry-run] [--map [PKG:]OLD=NEW ...]
                                [--allow-dirty] [--root PATH]

Run from (or with ``--root``) the root of a git checkout in the flat layout; ``--package`` (repeatable, default
``verifier``; ``all``: verifier, trainer, api in that order) names the packages.  For each it

1. checks, changing nothing: every ``PKG/*.py`` is in its table (or a ``--map``), no target exists,
   the package is flat (but for the subpackages it already had: ``api/routers/``) and the tree clean
   (``git status`` empty, unless ``--allow-dirty``); any failure in any package: exit 2, nothing changed;
2. rewrites every tracked text file (Python, Markdown, TOML, YAML, ``.ci/``, ``docker/``, ``schema/*.json``):
   ``from PKG import m`` (m a module), dotted names ``PKG.m`` (imports, ``monkeypatch.setattr``
   and ``mock.patch`` strings, ``python -m PKG.m``, ``module:function`` targets, prose), paths ``PKG/m.py``,
   and the bare name ``m.py`` of a renamed module where no other file has that name;
3. ``git mv``s the modules, writes each subpackage's ``__init__.py`` (a docstring, no import) and, for trainer
   and api, the package's own docstring (its folders, where its ``__init__.py`` is only a docstring), and
   sorts the imports of the rewritten Python files (``ruff check --select I --fix``, where ruff is installed);
4. prints what it did, and the lines it left for a person: the other bare ``m.py`` of renamed modules (in
   Markdown) and Python lines still over 120 characters (after breaking docstrings, comments and strings).

A module that stays at the package's root maps to itself (every ``python -m PKG.m`` of the docs and of the
checkpoints' metadata is such a module).  ``NEW`` is the dotted path below the package
(``--map my_claim=claims.my_claim``, ``--map trainer:my_loss=learning.my_loss``).  Certificates
(``checkpoints*/``, ``tests/**/data/``) are not touched.
"""

from __future__ import annotations

import argparse
import ast
import os
import re
import subprocess
import sys
import textwrap
from collections.abc import Iterable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # tools/reflow_lines.py, run as a script or loaded
from reflow_lines import MAX_LINE, reflow  # noqa: E402
from restructure_tables import (  # noqa: E402
    API_PACKAGES,
    API_TABLE,
    LAYOUT,
    PACKAGES,
    ROOT_DOCS,
    TABLE,
    TRAINER_PACKAGES,
    TRAINER_TABLE,
)

__all__ = ["LAYOUT", "MAX_LINE", "PACKAGES", "TABLE", "TABLES", "apply", "main", "plan", "reflow", "rewrite"]

TABLES: dict[str, dict[str, str]] = {"verifier": TABLE, "trainer": TRAINER_TABLE, "api": API_TABLE}
"""Per package its table, ``{old module: new dotted path below the package}``, in the order ``all`` runs them."""
DOCS: dict[str, dict[str, str]] = {"verifier": PACKAGES, "trainer": TRAINER_PACKAGES, "api": API_PACKAGES}
"""Per package, each new folder's docstring."""
KEEP: dict[str, frozenset[str]] = {"api": frozenset({"routers"})}
"""The subpackages a package has before the script, left as they are."""

TEXT_SUFFIXES = {".py", ".md", ".toml", ".txt", ".yaml", ".yml", ".cfg", ".ini", ".sh", ".rst"}
TEXT_NAMES = {".ci/run", "docker/Dockerfile"}
SKIP = re.compile(r"^(checkpoints[^/]*/|tests/(.+/)?data/)")
# its own examples stay flat; bench_structure.py runs in a checkout of either layout; the architecture is
# already written for the tree this script makes
SELF = {"tools/restructure.py", "tools/restructure_tables.py", "tools/restructure_verifier.py",
        "tests/tools/test_restructure.py", "tests/tools/test_restructure_packages.py", "bench/bench_structure.py",
        "docs/architecture.md"}


class RestructureError(Exception):
    """The tree cannot be restructured as it is (nothing was changed)."""


def plan(root: Path, table: dict[str, str], package: str = "verifier") -> dict[str, str]:
    """The moves of ``package`` in this tree, ``{old module: new dotted path}`` (only moved modules), after the
    checks."""
    folder = root / package
    if not (folder / "__init__.py").is_file():
        raise RestructureError(f"{folder} is not the {package} package")
    nested = sorted({p.parent.name for p in folder.glob("*/*.py")} - KEEP.get(package, frozenset()))
    if nested:
        raise RestructureError(f"{package}/ is not flat (already restructured?): subpackages {nested}")
    present = sorted(p.stem for p in folder.glob("*.py") if p.stem not in ("__init__", "__main__"))
    unknown = [m for m in present if m not in table]
    if unknown:
        raise RestructureError(
            f"{package}: modules not in the table: {', '.join(unknown)} (add them to tools/restructure_tables.py "
            f"or pass --map {'' if package == 'verifier' else package + ':'}OLD=NEW)")
    moves = {m: table[m] for m in present if table[m] != m}
    targets: dict[str, str] = {}
    for old, new in moves.items():
        if not re.fullmatch(r"[a-z_][a-z0-9_]*(\.[a-z_][a-z0-9_]*)+", new):
            raise RestructureError(f"{old} -> {new!r}: not a dotted path below {package}")
        if new in targets:
            raise RestructureError(f"{old} and {targets[new]} both map to {new}")
        targets[new] = old
        if new.split(".")[0] in present and table[new.split(".")[0]] == new.split(".")[0]:
            raise RestructureError(f"{old} -> {new}: {new.split('.')[0]} is a module that stays at the root")
        if new.split(".")[0] in KEEP.get(package, ()):
            raise RestructureError(f"{old} -> {new}: {package}/{new.split('.')[0]}/ is a subpackage left as it is")
    return moves


def _subpackages(moves: dict[str, str]) -> list[str]:
    """Every package the moves need (``a``, ``a.b``), parents first."""
    out = {".".join(new.split(".")[:i]) for new in moves.values() for i in range(1, new.count(".") + 1)}
    return sorted(out, key=lambda p: (p.count("."), p))


def _rewrite_from_imports(text: str, moves: dict[str, str], package: str = "verifier") -> tuple[str, int]:
    """``from PKG import m [as a], x`` with m a moved module: one ``from PKG.sub import m`` each."""
    try:
        tree = ast.parse(text)
    except SyntaxError:
        return text, 0
    nodes = [n for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module == package
             and n.level == 0 and any(a.name in moves for a in n.names)]
    if not nodes:
        return text, 0
    lines = text.splitlines(keepends=True)
    for node in sorted(nodes, key=lambda n: n.lineno, reverse=True):
        first = lines[node.lineno - 1]
        indent = first[: len(first) - len(first.lstrip())]
        stmts = []
        kept = [a for a in node.names if a.name not in moves]
        if kept:
            stmts.append(f"from {package} import " + ", ".join(
                a.name + (f" as {a.asname}" if a.asname else "") for a in kept))
        for a in node.names:
            if a.name in moves:
                pkg, _, leaf = (f"{package}." + moves[a.name]).rpartition(".")
                alias = a.asname or a.name
                stmts.append(f"from {pkg} import {leaf}" + (f" as {alias}" if alias != leaf else ""))
        end = lines[node.end_lineno - 1]
        tail = end[node.end_col_offset:]
        lines[node.lineno - 1: node.end_lineno] = ["".join(
            f"{indent}{s}\n" for s in stmts[:-1]) + indent + stmts[-1] + tail]
    return "".join(lines), len(nodes)


def rewrite(text: str, moves: dict[str, str], bare: frozenset[str] = frozenset(),
            package: str = "verifier") -> tuple[str, int]:
    """``text`` with every reference to a moved module of ``package`` rewritten, and the number of rewrites.
    ``bare``: the renamed modules whose file name alone (``compositional_proof.py``) is no other file's in the
    repository; such a name becomes the new path."""
    pk = re.escape(package)
    names = "|".join(sorted(map(re.escape, moves), key=len, reverse=True))
    dotted = re.compile(rf"(?<![\w.]){pk}\.({names})\b")
    text, n1 = dotted.subn(lambda m: f"{package}." + moves[m.group(1)], text)
    path = re.compile(rf"(?<!tests/)(?<![\w.-]){pk}/({names})\.py\b")
    text, n2 = path.subn(lambda m: f"{package}/" + moves[m.group(1)].replace(".", "/") + ".py", text)
    n3 = 0
    if bare:
        alone = re.compile(r"(?<![\w/.-])(" + "|".join(sorted(bare, key=len, reverse=True)) + r")\.py\b")
        text, n3 = alone.subn(lambda m: f"{package}/" + moves[m.group(1)].replace(".", "/") + ".py", text)
    # last: its output (``from verifier.encoding import network``) would match ``verifier.encoding`` above
    text, count = _rewrite_from_imports(text, moves, package)
    return text, count + n1 + n2 + n3


def unique_renamed(files: list[str], moves: dict[str, str]) -> frozenset[str]:
    """The renamed modules (leaf name changed) whose ``OLD.py`` is the file name of one tracked file only."""
    names = [Path(f).name for f in files]
    return frozenset(old for old, new in moves.items()
                     if new.rsplit(".", 1)[-1] != old and names.count(f"{old}.py") == 1)


def _tracked(root: Path) -> list[str]:
    out = subprocess.run(["git", "ls-files", "-z"], cwd=root, capture_output=True, text=True, check=True)
    return [f for f in out.stdout.split("\0") if f]


def _is_text_target(rel: str) -> bool:
    if SKIP.match(rel) or rel in SELF:
        return False
    return (Path(rel).suffix in TEXT_SUFFIXES or rel in TEXT_NAMES or rel.startswith("docker/")
            or (rel.startswith("schema/") and rel.endswith(".json")))


def _leftovers(root: Path, files: list[str], moves: dict[str, str]) -> list[str]:
    """Lines a person should look at: bare ``m.py`` of a renamed module, and Python lines over 120 (ruff's E501)."""
    renamed = {old for old, new in moves.items() if new.rsplit(".", 1)[-1] != old}
    bare = re.compile(r"(?<![\w/.-])(" + "|".join(sorted(renamed, key=len, reverse=True)) + r")\.py\b")
    notes = []
    for rel in files:
        path = root / rel
        if not path.is_file():
            continue
        for i, line in enumerate(path.read_text().splitlines(), 1):
            if renamed and rel.endswith(".md") and bare.search(line):
                notes.append(f"{rel}:{i}: bare name of a renamed module: {line.strip()[:100]}")
    py = [rel for rel in files if rel.endswith(".py") and (root / rel).is_file()]
    if py:
        out = subprocess.run([sys.executable, "-m", "ruff", "check", "--select", "E501", "--output-format",
                              "concise", "--quiet", *py], cwd=root, capture_output=True, text=True)
        notes += [line for line in out.stdout.splitlines() if "E501" in line]
    return notes


def _regenerate_schema(root: Path) -> list[str]:
    """The published schema written again from the moved models (their docstrings are its descriptions)."""
    schema = root / "schema" / "lyapcert-v1.schema.json"
    if not schema.is_file():
        return []
    out = subprocess.run([sys.executable, "-m", "verifier", "schema"], cwd=root, capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": str(root)})
    if out.returncode != 0:
        return [f"schema NOT regenerated (python -m verifier schema: {out.returncode}): {out.stderr.strip()[-300:]}"]
    changed = out.stdout != schema.read_text()
    schema.write_text(out.stdout)
    return [f"regenerate schema/lyapcert-v1.schema.json (python -m verifier schema): "
            f"{'changed' if changed else 'unchanged'} after the rewrite"]


def _new_rel(rel: str, moves: dict[str, str], package: str = "verifier") -> str:
    parts = rel.split("/")
    if len(parts) == 2 and parts[0] == package and parts[1].endswith(".py") and parts[1][:-3] in moves:
        return f"{package}/" + moves[parts[1][:-3]].replace(".", "/") + ".py"
    return rel


def _root_doc(root: Path, package: str) -> list[str]:
    """The package's own ``__init__.py`` given ``ROOT_DOCS[package]`` (its folders) where that file is only a
    docstring; the report's lines."""
    doc = ROOT_DOCS.get(package)
    init = root / package / "__init__.py"
    if doc is None:
        return []
    body = ast.parse(init.read_text()).body
    if len(body) > 1 or body and not (isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
                                      and isinstance(body[0].value.value, str)):
        return [f"{package}/__init__.py is more than a docstring: its list of modules is left for a person"]
    init.write_text(f'"""{doc}\n"""\n')
    return [f"write {package}/__init__.py's docstring (its folders)"]


def apply(root: Path, table: dict[str, str], dry_run: bool = False, allow_dirty: bool = False,
          package: str = "verifier") -> list[str]:
    """Restructure ``package`` in ``root`` (checks first; nothing changes if one fails).  Returns the report's
    lines."""
    moves = plan(root, table, package)
    if not allow_dirty and not dry_run:
        status = subprocess.run(["git", "status", "--porcelain"], cwd=root, capture_output=True, text=True,
                                check=True).stdout.strip()
        if status:
            raise RestructureError("the working tree has changes (commit them, or pass --allow-dirty):\n"
                                   + status)
    report = [f"{package}: move {len(moves)} modules into {len(_subpackages(moves))} subpackages"
              + (" (dry run: nothing changed)" if dry_run else "")]
    report += [f"  {package}/{old}.py -> {package}/{new.replace('.', '/')}.py" for old, new in sorted(
        moves.items(), key=lambda kv: kv[1])]
    new_texts: dict[str, str] = {}
    tracked = _tracked(root)
    bare = unique_renamed(tracked, moves)
    for rel in tracked:
        path = root / rel
        if not _is_text_target(rel) or not path.is_file():
            continue
        try:
            text = path.read_text()
        except UnicodeDecodeError:
            continue
        new, count = rewrite(text, moves, bare, package)
        if count:
            new_texts[rel] = new
            report.append(f"rewrite {rel}: {count} reference(s)")
    if dry_run:
        return report
    for pkg in _subpackages(moves):
        folder = root / package / pkg.replace(".", "/")
        folder.mkdir(parents=True, exist_ok=True)
        leaves = sorted(new.rsplit(".", 1)[1] for new in moves.values() if new.rsplit(".", 1)[0] == pkg)
        leaves += sorted(f"{sub.rsplit('.', 1)[1]}/" for sub in _subpackages(moves) if sub.rpartition(".")[0] == pkg)
        listing = textwrap.fill("Modules: " + ", ".join(f"``{m}``" for m in leaves) + ".", MAX_LINE - 4)
        doc = DOCS.get(package, {}).get(pkg, f"The {package}'s ``{pkg}`` modules.")
        (folder / "__init__.py").write_text(f'"""{doc}\n\n{listing}\n"""\n')
        subprocess.run(["git", "add", str(folder / "__init__.py")], cwd=root, check=True)
        report.append(f"write {package}/{pkg.replace('.', '/')}/__init__.py")
    for old, new in moves.items():
        subprocess.run(["git", "mv", f"{package}/{old}.py", f"{package}/{new.replace('.', '/')}.py"],
                       cwd=root, check=True)
    written = []
    for rel, text in new_texts.items():
        target = _new_rel(rel, moves, package)
        (root / target).write_text(text)
        written.append(target)
    report += _root_doc(root, package)
    py = [f for f in written if f.endswith(".py")]
    if py:
        ruff = subprocess.run([sys.executable, "-m", "ruff", "check", "--select", "I", "--fix", "--quiet", *py],
                              cwd=root, capture_output=True, text=True)
        report.append("sort imports (ruff --select I --fix): " + (
            "done" if ruff.returncode == 0 else f"ruff answered {ruff.returncode}: {ruff.stdout}{ruff.stderr}"))
        for rel in py:
            text = (root / rel).read_text()
            if reflow(text) != text:
                (root / rel).write_text(reflow(text))
                report.append(f"reflow {rel}: docstring or comment lines over {MAX_LINE} characters")
    if package == "verifier":
        report += _regenerate_schema(root)
    notes = _leftovers(root, written, moves)
    report.append(f"{len(written)} files rewritten; {len(notes)} line(s) to look at" + (":" if notes else ""))
    report += [f"  {n}" for n in notes]
    return report


def _tables(packages: Iterable[str], maps: list[str]) -> dict[str, dict[str, str]]:
    """Each package's table with the ``--map [PKG:]OLD=NEW`` items (no ``PKG:``: the first package's);
    ValueError (one line) for a malformed item."""
    tables = {pkg: dict(TABLES[pkg]) for pkg in packages}
    for item in maps:
        pkg, colon, rest = item.partition(":")
        if not colon:
            pkg, rest = next(iter(tables)), item
        old, sep, new = rest.partition("=")
        if not sep or not old.strip() or not new.strip():
            raise ValueError(f"--map {item!r}: expected [PKG:]OLD=NEW")
        if pkg not in tables:
            raise ValueError(f"--map {item!r}: {pkg} is not one of the packages run ({', '.join(tables)})")
        tables[pkg][old.strip()] = new.strip()
    return tables


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--root", type=Path, default=Path.cwd(), help="the checkout (default: the current folder)")
    p.add_argument("--package", action="append", choices=[*TABLES, "all"],
                   help="a package to restructure (repeatable; all: verifier, trainer, api; default: verifier)")
    p.add_argument("--dry-run", action="store_true", help="check and print the plan; change nothing")
    p.add_argument("--map", action="append", default=[], metavar="[PKG:]OLD=NEW",
                   help="one more module: PKG/OLD.py -> PKG.NEW (dotted; OLD=OLD keeps it at the root; "
                        "PKG: the first package when left out)")
    p.add_argument("--allow-dirty", action="store_true", help="run on a tree with uncommitted changes")
    args = p.parse_args(argv)
    chosen = args.package or ["verifier"]
    packages = list(TABLES) if "all" in chosen else list(dict.fromkeys(chosen))
    try:
        tables = _tables(packages, args.map)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    root = args.root.resolve()
    report: list[str] = []
    try:
        for pkg in packages:  # every check of every package before the first change
            plan(root, tables[pkg], pkg)
        for n, pkg in enumerate(packages):
            report += apply(root, tables[pkg], dry_run=args.dry_run, allow_dirty=args.allow_dirty or n > 0,
                            package=pkg)
    except RestructureError as exc:
        changed = " (in the packages before it: see git status)" if report else ""
        print(f"error: {exc}\nnothing was changed{changed}", file=sys.stderr)
        return 2
    print("\n".join(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
