"""Move ``verifier/``'s flat modules into subpackages and rewrite every reference to them (issue 35).

    python tools/restructure_verifier.py [--dry-run] [--map OLD=NEW ...] [--allow-dirty] [--root PATH]

Run from (or with ``--root``) the root of a git checkout in the flat layout.  It

1. checks, changing nothing: every ``verifier/*.py`` is in ``TABLE`` (or a ``--map``), no target exists,
   the tree is flat and clean (``git status`` empty, unless ``--allow-dirty``); any failure: exit 2;
2. rewrites every tracked text file (Python, Markdown, TOML, YAML, ``.ci/``, ``docker/``, ``schema/*.json``):
   ``from verifier import m`` (m a module), dotted names ``verifier.m`` (imports, ``monkeypatch.setattr``
   and ``mock.patch`` strings, ``python -m verifier.m``, prose), paths ``verifier/m.py``, and the bare name
   ``m.py`` of a renamed module where no other file has that name;
3. ``git mv``s the modules, writes each subpackage's ``__init__.py`` (a docstring, no import), and sorts the
   imports of the rewritten Python files (``ruff check --select I --fix``, where ruff is installed);
4. prints what it did, and the lines it left for a person: the other bare ``m.py`` of renamed modules (in
   Markdown) and Python lines still over 120 characters (after breaking docstrings, comments and strings).

A module that stays at ``verifier/``'s root maps to itself.  ``NEW`` is the dotted path below ``verifier``
(``--map my_claim=claims.my_claim``).  Certificates (``checkpoints*/``, ``tests/**/data/``) are not touched.
"""

from __future__ import annotations

import argparse
import ast
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # tools/reflow_lines.py, run as a script or loaded
from reflow_lines import MAX_LINE, reflow  # noqa: E402

LAYOUT: dict[str, str] = {
    # the root: the entry point and the vocabulary of what goes in and comes out (the public imports)
    "": "verify options results kinds progress report_words",
    "model": "certificate certificate_io certificate_limits certificate_systems certificate_build system_file "
             "torch_import onnx_import known_cases polyhedral",
    "compiled": "problem linear disturbance equilibrium scaling roundoff affinity "
                "separable_problem separable_eval separable_parts separable_units",
    "encoding": "operators milp bounds cutoff_bounds encoding=network conditions univariate region_hull splitting",
    "solvers": "highs_backend crosscheck_cvxpy ray_executor deadline subproblem",
    "strategies": "monolithic monolithic_plan level_set level_units block_box attack driver",
    "strategies.compositional": "compositional_verify=strategy compositional=milps compositional_floors=floors "
                                "compositional_proof=proof compositional_verdict=verdict "
                                "compositional_counterexample=counterexample compositional_region=region "
                                "separable_attack compositional_robust=robust",
    "claims": "claim_stage=stage claims=proven roa start_set sublevel robust rechecked_solve level_point guarantee "
              "string_ceiling disturbance_gain",
    "cli": "cli=main cli_check=check cli_onnx=from_onnx cli_options=flags table",
}
"""Per folder below ``verifier/`` its modules; ``old=new`` renames (a prefix the folder now says).  A module not
in the tree is skipped (``compositional_robust`` and ``disturbance_gain``: issue 30's branch, once merged;
``level_point``: main after ``0fbc1b7``)."""
TABLE: dict[str, str] = {
    old: ".".join(filter(None, (pkg, new or old)))
    for pkg, names in LAYOUT.items() for old, _, new in (name.partition("=") for name in names.split())}
"""``{old module: new dotted path below verifier}``; a module at the root maps to itself."""

PACKAGES: dict[str, str] = {
    "model": "The certificate document (``lyapcert/v1``): the pydantic models, their limits, reading and writing\n"
             "them, certificates built from arrays, torch or ONNX networks and ``SYSTEM.json``, and the\n"
             "certificates with closed-form answers.",
    "compiled": "A certificate compiled once into float64 arrays: ``Problem`` (the networks, the closed loop, the\n"
                "region, the claim) and ``SeparableProblem`` (W, h, pi, the boxes, weights, parts and units, at\n"
                "O(N)); the disturbance, the units every problem is solved in, the rounding error of a float64\n"
                "violation, the equilibrium check, a controller's distance from an affine law.",
    "encoding": "The encoding layer: operators with their three faces (forward, interval, encode), pre-activation\n"
                "bounds, the solver-neutral MILP, networks and the Lyapunov conditions (paper eq. 7a, 7b) as\n"
                "constraints, exact graphs and hulls of small controllers, and sound splits of a box.",
    "solvers": "Solvers and how a sub-problem is run: HiGHS (``HighsSolver``), the CVXPY cross-check, one box's\n"
               "sub-problem re-checked in float64 (``solve_box``), Ray tasks, one request's deadline.",
    "strategies": "The strategies, peers that take a compiled problem and return per condition its bounds, points\n"
                  "and a provisional ``proven``: monolithic (its plans: level set, block box; its driver and the\n"
                  "attack before the MILPs) and, in ``compositional/``, the compositional proof.",
    "strategies.compositional": "The compositional strategy for a separable V, any N: the attack, the floors,\n"
                                "the parts' MILPs, what they prove, the verdicts, the counterexamples and the\n"
                                "region, in order under one deadline.",
    "claims": "The one claim stage every strategy's results pass (``stage.settle``) and what it derives: what a\n"
              "verified bound proves, the region of attraction, the start set s*, the sublevel and robust\n"
              "claims, the guarantee in metres, the string-stability ceiling.",
    "cli": "The command line (``python -m verifier``): ``verify``, ``check``, ``schema``, ``from-onnx``, the flags\n"
           "derived from the options, plain-text tables.",
}

TEXT_SUFFIXES = {".py", ".md", ".toml", ".txt", ".yaml", ".yml", ".cfg", ".ini", ".sh", ".rst"}
TEXT_NAMES = {".ci/run", "docker/Dockerfile"}
SKIP = re.compile(r"^(checkpoints[^/]*/|tests/(.+/)?data/)")
# its own examples stay flat; bench_structure.py runs in a checkout of either layout; the architecture is
# already written for the tree this script makes
SELF = {"tools/restructure_verifier.py", "tests/tools/test_restructure_verifier.py", "bench/bench_structure.py",
        "docs/architecture.md"}


class RestructureError(Exception):
    """The tree cannot be restructured as it is (nothing was changed)."""


def plan(root: Path, table: dict[str, str]) -> dict[str, str]:
    """The moves for this tree, ``{old module: new dotted path}`` (only moved modules), after the checks."""
    verifier = root / "verifier"
    if not (verifier / "__init__.py").is_file():
        raise RestructureError(f"{verifier} is not the verifier package")
    nested = sorted(p.parent.name for p in verifier.glob("*/*.py"))
    if nested:
        raise RestructureError(f"verifier/ is not flat (already restructured?): subpackages {sorted(set(nested))}")
    present = sorted(p.stem for p in verifier.glob("*.py") if p.stem not in ("__init__", "__main__"))
    unknown = [m for m in present if m not in table]
    if unknown:
        raise RestructureError(
            f"modules not in the table: {', '.join(unknown)} (add them to TABLE or pass --map OLD=NEW)")
    moves = {m: table[m] for m in present if table[m] != m}
    targets: dict[str, str] = {}
    for old, new in moves.items():
        if not re.fullmatch(r"[a-z_][a-z0-9_]*(\.[a-z_][a-z0-9_]*)+", new):
            raise RestructureError(f"{old} -> {new!r}: not a dotted path below verifier")
        if new in targets:
            raise RestructureError(f"{old} and {targets[new]} both map to {new}")
        targets[new] = old
        if new.split(".")[0] in present and table[new.split(".")[0]] == new.split(".")[0]:
            raise RestructureError(f"{old} -> {new}: {new.split('.')[0]} is a module that stays at the root")
    return moves


def _subpackages(moves: dict[str, str]) -> list[str]:
    """Every package the moves need (``a``, ``a.b``), parents first."""
    out = {".".join(new.split(".")[:i]) for new in moves.values() for i in range(1, new.count(".") + 1)}
    return sorted(out, key=lambda p: (p.count("."), p))


def _rewrite_from_imports(text: str, moves: dict[str, str]) -> tuple[str, int]:
    """``from verifier import m [as a], x`` with m a moved module: one ``from verifier.pkg import m`` each."""
    try:
        tree = ast.parse(text)
    except SyntaxError:
        return text, 0
    nodes = [n for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module == "verifier"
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
            stmts.append("from verifier import " + ", ".join(
                a.name + (f" as {a.asname}" if a.asname else "") for a in kept))
        for a in node.names:
            if a.name in moves:
                pkg, _, leaf = ("verifier." + moves[a.name]).rpartition(".")
                alias = a.asname or a.name
                stmts.append(f"from {pkg} import {leaf}" + (f" as {alias}" if alias != leaf else ""))
        end = lines[node.end_lineno - 1]
        tail = end[node.end_col_offset:]
        lines[node.lineno - 1: node.end_lineno] = ["".join(
            f"{indent}{s}\n" for s in stmts[:-1]) + indent + stmts[-1] + tail]
    return "".join(lines), len(nodes)


def rewrite(text: str, moves: dict[str, str], bare: frozenset[str] = frozenset()) -> tuple[str, int]:
    """``text`` with every reference to a moved module rewritten, and the number of rewrites.  ``bare``: the
    renamed modules whose file name alone (``compositional_proof.py``) is no other file's in the repository;
    such a name becomes the new path."""
    names = "|".join(sorted(map(re.escape, moves), key=len, reverse=True))
    dotted = re.compile(rf"(?<![\w.])verifier\.({names})\b")
    text, n1 = dotted.subn(lambda m: "verifier." + moves[m.group(1)], text)
    path = re.compile(rf"(?<!tests/)(?<![\w.-])verifier/({names})\.py\b")
    text, n2 = path.subn(lambda m: "verifier/" + moves[m.group(1)].replace(".", "/") + ".py", text)
    n3 = 0
    if bare:
        alone = re.compile(r"(?<![\w/.-])(" + "|".join(sorted(bare, key=len, reverse=True)) + r")\.py\b")
        text, n3 = alone.subn(lambda m: "verifier/" + moves[m.group(1)].replace(".", "/") + ".py", text)
    # last: its output (``from verifier.encoding import network``) would match ``verifier.encoding`` above
    text, count = _rewrite_from_imports(text, moves)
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


def _new_rel(rel: str, moves: dict[str, str]) -> str:
    parts = rel.split("/")
    if len(parts) == 2 and parts[0] == "verifier" and parts[1].endswith(".py") and parts[1][:-3] in moves:
        return "verifier/" + moves[parts[1][:-3]].replace(".", "/") + ".py"
    return rel


def apply(root: Path, table: dict[str, str], dry_run: bool = False, allow_dirty: bool = False) -> list[str]:
    """Restructure ``root`` (checks first; nothing changes if one fails).  Returns the report's lines."""
    moves = plan(root, table)
    if not allow_dirty and not dry_run:
        status = subprocess.run(["git", "status", "--porcelain"], cwd=root, capture_output=True, text=True,
                                check=True).stdout.strip()
        if status:
            raise RestructureError("the working tree has changes (commit them, or pass --allow-dirty):\n"
                                   + status)
    report = [f"move {len(moves)} modules into {len(_subpackages(moves))} subpackages"
              + (" (dry run: nothing changed)" if dry_run else "")]
    report += [f"  verifier/{old}.py -> verifier/{new.replace('.', '/')}.py" for old, new in sorted(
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
        new, count = rewrite(text, moves, bare)
        if count:
            new_texts[rel] = new
            report.append(f"rewrite {rel}: {count} reference(s)")
    if dry_run:
        return report
    for pkg in _subpackages(moves):
        folder = root / "verifier" / pkg.replace(".", "/")
        folder.mkdir(parents=True, exist_ok=True)
        leaves = sorted(new.rsplit(".", 1)[1] for new in moves.values() if new.rsplit(".", 1)[0] == pkg)
        leaves += sorted(f"{sub.rsplit('.', 1)[1]}/" for sub in _subpackages(moves) if sub.rpartition(".")[0] == pkg)
        listing = textwrap.fill("Modules: " + ", ".join(f"``{m}``" for m in leaves) + ".", MAX_LINE - 4)
        doc = PACKAGES.get(pkg, f"The verifier's ``{pkg}`` modules.")
        (folder / "__init__.py").write_text(f'"""{doc}\n\n{listing}\n"""\n')
        subprocess.run(["git", "add", str(folder / "__init__.py")], cwd=root, check=True)
        report.append(f"write verifier/{pkg.replace('.', '/')}/__init__.py")
    for old, new in moves.items():
        subprocess.run(["git", "mv", f"verifier/{old}.py", f"verifier/{new.replace('.', '/')}.py"],
                       cwd=root, check=True)
    written = []
    for rel, text in new_texts.items():
        target = _new_rel(rel, moves)
        (root / target).write_text(text)
        written.append(target)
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
    report += _regenerate_schema(root)
    notes = _leftovers(root, written, moves)
    report.append(f"{len(written)} files rewritten; {len(notes)} line(s) to look at" + (":" if notes else ""))
    report += [f"  {n}" for n in notes]
    return report


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--root", type=Path, default=Path.cwd(), help="the checkout (default: the current folder)")
    p.add_argument("--dry-run", action="store_true", help="check and print the plan; change nothing")
    p.add_argument("--map", action="append", default=[], metavar="OLD=NEW",
                   help="one more module: verifier/OLD.py -> verifier.NEW (dotted; OLD=OLD keeps it at the root)")
    p.add_argument("--allow-dirty", action="store_true", help="run on a tree with uncommitted changes")
    args = p.parse_args(argv)
    table = dict(TABLE)
    for item in args.map:
        old, sep, new = item.partition("=")
        if not sep or not old or not new:
            print(f"error: --map {item!r}: expected OLD=NEW", file=sys.stderr)
            return 2
        table[old.strip()] = new.strip()
    try:
        report = apply(args.root.resolve(), table, dry_run=args.dry_run, allow_dirty=args.allow_dirty)
    except RestructureError as exc:
        print(f"error: {exc}\nnothing was changed", file=sys.stderr)
        return 2
    print("\n".join(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
