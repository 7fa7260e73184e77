"""``tools/restructure_verifier.py`` (issue 35) on a small flat tree of its own: the moves, every kind of
reference rewritten, the moved package still runs, and a tree it does not know is left exactly as it was."""

from __future__ import annotations

import ast
import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "tools" / "restructure.py"
_spec = importlib.util.spec_from_file_location("restructure", SCRIPT)
rv = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rv)

FILES = {
    "verifier/__init__.py": '_LAZY = {"from_torch": "verifier.torch_import"}\n',
    "verifier/__main__.py": "import sys\n\nfrom verifier.cli import main\n\nsys.exit(main())\n",
    "verifier/certificate.py": '"""The models (``verifier.certificate``)."""\n\nFORMAT = "lyapcert/v1"\n',
    "verifier/torch_import.py": "def from_torch():\n    return 1\n",
    "verifier/encoding.py": "from verifier.certificate import FORMAT\n\n\ndef encode():\n    return FORMAT\n",
    "verifier/claims.py": "from verifier import encoding\n\n\ndef proven():\n    return encoding.encode()\n",
    "verifier/cli_options.py": "from verifier import claims, verify\n\n\ndef run():\n    return verify.go(claims)\n",
    "verifier/cli.py": "import verifier.cli_options as cli_options\n\n\ndef main():\n"
                       "    return 0 if cli_options.run() == 'lyapcert/v1' else 1\n",
    "verifier/verify.py": "def go(claims):\n    return claims.proven()\n",
    "tests/verifier/test_claims.py": (
        "from verifier import certificate, verify\n"
        "from verifier.claims import proven\n\n\n"
        "def test_it(monkeypatch):\n"
        "    monkeypatch.setattr(\"verifier.encoding.encode\", lambda: 1)  # tests/verifier/test_claims.py\n"),
    "docs/a.md": "See verifier/claims.py, [cli](../verifier/cli_options.py), tests/verifier/test_claims.py,\n"
                 "`python -m verifier.cli` and ``verifier.certificate.FORMAT``; metadata.verifier.claims stays.\n"
                 "Bare: `cli_options.py` (one file of that name), `cli.py` (two: left as it is).\n",
    "trainer/cli.py": "",
    "checkpoints/x.json": '{"note": "verifier.claims"}\n',
}
TABLE = {"certificate": "model.certificate", "torch_import": "model.torch_import", "encoding": "encoding.network",
         "claims": "claims.proven", "cli_options": "cli.flags", "cli": "cli.main", "verify": "verify"}


def _git(root: Path, *args: str) -> str:
    return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, check=True).stdout


def _tree(tmp_path: Path, extra: dict[str, str] | None = None) -> Path:
    for rel, text in {**FILES, **(extra or {})}.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    _git(tmp_path, "init", "-q")
    _git(tmp_path, "add", "-A")
    _git(tmp_path, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "flat")
    return tmp_path


def _run(root: Path, *args: str) -> subprocess.CompletedProcess[str]:
    code = ("import sys, importlib.util as u; s = u.spec_from_file_location('r', sys.argv[1]);"
            " m = u.module_from_spec(s); s.loader.exec_module(m); m.TABLE.clear(); m.TABLE.update(eval(sys.argv[2]));"
            " sys.exit(m.main(sys.argv[3:]))")
    return subprocess.run([sys.executable, "-c", code, str(SCRIPT), repr(TABLE), "--root", str(root), *args],
                          capture_output=True, text=True)


def test_the_table_covers_every_module_of_this_tree_once() -> None:
    verifier = SCRIPT.parents[1] / "verifier"
    flat = sorted(p.stem for p in verifier.glob("*.py") if p.stem not in ("__init__", "__main__"))
    if (SCRIPT.parents[1] / "verifier" / "strategies").is_dir():
        pytest.skip("this tree is already restructured")
    missing = [m for m in flat if m not in rv.TABLE]
    assert not missing, f"add to LAYOUT: {missing}"
    assert len(set(rv.TABLE.values())) == len(rv.TABLE)
    folders: dict[str, int] = {}
    for new in rv.TABLE.values():
        folders[new.rpartition(".")[0]] = folders.get(new.rpartition(".")[0], 0) + 1
    assert max(folders.values()) <= 15, folders


def test_moves_rewrites_and_the_package_still_runs(tmp_path: Path) -> None:
    root = _tree(tmp_path)
    out = _run(root)
    assert out.returncode == 0, out.stderr
    assert "move 6 modules into 4 subpackages" in out.stdout
    read = lambda rel: (root / rel).read_text()  # noqa: E731
    assert not (root / "verifier/claims.py").exists() and (root / "verifier/claims/proven.py").is_file()
    assert read("verifier/__init__.py") == '_LAZY = {"from_torch": "verifier.model.torch_import"}\n'
    assert "from verifier.cli.main import main" in read("verifier/__main__.py")
    assert "from verifier.encoding import network as encoding" in read("verifier/claims/proven.py")
    assert "from verifier.model.certificate import FORMAT" in read("verifier/encoding/network.py")
    assert "import verifier.cli.flags as cli_options" in read("verifier/cli/main.py")
    flags = read("verifier/cli/flags.py")
    assert "from verifier import verify" in flags and "from verifier.claims import proven as claims" in flags
    test = read("tests/verifier/test_claims.py")
    assert "from verifier.model import certificate" in test and "from verifier import verify" in test
    assert "from verifier.claims.proven import proven" in test and '"verifier.encoding.network.encode"' in test
    assert "# tests/verifier/test_claims.py" in test  # a test's own path is not the verifier's
    assert read("docs/a.md") == (
        "See verifier/claims/proven.py, [cli](../verifier/cli/flags.py), tests/verifier/test_claims.py,\n"
        "`python -m verifier.cli.main` and ``verifier.model.certificate.FORMAT``; metadata.verifier.claims stays.\n"
        "Bare: `verifier/cli/flags.py` (one file of that name), `cli.py` (two: left as it is).\n")
    assert read("checkpoints/x.json") == FILES["checkpoints/x.json"]
    init = read("verifier/claims/__init__.py")
    assert "``proven``" in init and "import" not in init
    ast.parse(init)
    assert "verifier/certificate.py -> verifier/model/certificate.py" in _git(root, "status")
    run = subprocess.run([sys.executable, "-m", "verifier"], cwd=root, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    again = _run(root, "--allow-dirty")
    assert again.returncode == 2 and "not flat" in again.stderr


def test_an_unknown_module_fails_and_changes_nothing(tmp_path: Path) -> None:
    root = _tree(tmp_path, {"verifier/new_claim.py": "from verifier.claims import proven\n"})
    before = {p: p.read_bytes() for p in root.rglob("*") if p.is_file() and ".git" not in p.parts}
    out = _run(root)
    assert out.returncode == 2 and "new_claim" in out.stderr and "nothing was changed" in out.stderr
    assert "Traceback" not in out.stderr
    after = {p: p.read_bytes() for p in root.rglob("*") if p.is_file() and ".git" not in p.parts}
    assert after == before and _git(root, "status", "--porcelain") == ""
    mapped = _run(root, "--map", "new_claim=claims.new_claim")
    assert mapped.returncode == 0, mapped.stderr
    assert (root / "verifier/claims/new_claim.py").read_text() == "from verifier.claims.proven import proven\n"


def test_a_dirty_tree_and_a_clash_are_refused(tmp_path: Path) -> None:
    root = _tree(tmp_path)
    (root / "docs/a.md").write_text("changed\n")
    out = _run(root)
    assert out.returncode == 2 and "working tree has changes" in out.stderr
    assert (root / "verifier/claims.py").is_file()
    with pytest.raises(rv.RestructureError, match="both map to"):
        rv.plan(root, {**TABLE, "cli": "claims.proven"})
    with pytest.raises(rv.RestructureError, match="stays at the root"):
        rv.plan(root, {**TABLE, "claims": "verify.claims"})


def test_reflow_breaks_docstrings_comments_and_strings_without_changing_the_code() -> None:
    long = "word " * 30
    src = (f'"""{long}"""\n\n\ndef f(x):\n    """Doc.\n\n    * {long}\n    """\n'
           f"    y = x  # {long}\n    # {long}\n    return g(\"{long}\", y)\n")
    out = rv.reflow(src)
    assert max(map(len, out.splitlines())) <= rv.MAX_LINE
    strip = lambda t: ast.dump(ast.parse(t)).replace(" ", "").replace("\\n", "")  # noqa: E731
    assert strip(out) == strip(src)  # the same program, the same strings but for where lines break
    assert "      word" in out  # a bullet's continuation two further in
    assert rv.reflow("x = 1\n") == "x = 1\n"


def test_the_architecture_names_the_files_this_script_makes() -> None:
    """docs/architecture.md is written for the tree after the script: its ``verifier/...py`` paths are the
    table's targets (flat tree) or files (restructured tree), and its folder table names every module."""
    root = SCRIPT.parents[1]
    text = (root / "docs" / "architecture.md").read_text()
    named = set(re.findall(r"verifier/[a-z_/]+\.py", text))
    listed = set(re.findall(r"`([a-z_]+)`", text.split("## The folders", 1)[1].split("## Where", 1)[0]))
    if (root / "verifier" / "strategies").is_dir():
        assert not [p for p in named if not (root / p).is_file()]
        modules = {p.stem for p in (root / "verifier").rglob("*.py") if p.stem != "__init__"}
    else:
        made = {"verifier/" + new.replace(".", "/") + ".py" for new in rv.TABLE.values()}
        assert named <= made, sorted(named - made)
        modules = {rv.TABLE[p.stem].rsplit(".", 1)[-1] for p in (root / "verifier").glob("*.py")
                   if p.stem in rv.TABLE}
    assert modules <= listed, f"add to docs/architecture.md's folder table: {sorted(modules - listed)}"
