"""``tools/restructure.py --package trainer|api`` (issue 35): a small flat trainer/ and api/ of its own moved and
still running (``python -m trainer``, ``python -m trainer.start_set``, ``python -m api``), api/routers/ left as
it was, every check of every package before the first change; and the real tables against the real tree: every
module in one, no folder over 15, every ``python -m trainer.m`` of the docs and the checkpoints at the root."""

from __future__ import annotations

import importlib.util
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "tools" / "restructure.py"
_spec = importlib.util.spec_from_file_location("restructure", SCRIPT)
rs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rs)

FILES = {
    "trainer/__init__.py": '"""The trainer."""\n',
    "trainer/__main__.py": "import sys\n\nfrom trainer.cli import main\n\nsys.exit(main())\n",
    "trainer/cli.py": "from trainer import loop\nfrom trainer.config import X\n\n\ndef main():\n"
                      "    return loop.run(X)\n",
    "trainer/config.py": "X = 0\n",
    "trainer/loop.py": "def run(x):\n    return x\n",
    "trainer/start_set.py": "from trainer.loop import run\n\nif __name__ == '__main__':\n"
                            "    raise SystemExit(run(0))\n",
    "api/__init__.py": "",
    "api/__main__.py": "import sys\n\nfrom api.app import create\n\nsys.exit(0 if create() else 1)\n",
    "api/app.py": "from api.jobs import Manager\n\n\ndef create():\n    return Manager()\n",
    "api/jobs.py": "class Manager:\n    pass\n",
    "api/routers/__init__.py": "",
    "api/routers/jobs.py": "from api import jobs\n\nMANAGER = jobs.Manager\n",
    "tests/api/test_jobs.py": 'def test_it(monkeypatch):\n    monkeypatch.setattr("api.jobs.Manager", int)\n',
    "docs/b.md": "`uvicorn api.app:create --factory`, api/jobs.py, api/routers/jobs.py, "
                 "`python -m trainer.start_set`,\ntrainer/loop.py, ``trainer.loop.run``, tests/trainer/test_loop.py.\n",
    "checkpoints/y.json": '{"command": "python -m trainer.loop"}\n',
}
TABLES = {"trainer": {"cli": "cli.main", "config": "config", "loop": "run.loop", "start_set": "start_set"},
          "api": {"app": "app", "jobs": "jobs.manager"}}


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
            " m = u.module_from_spec(s); s.loader.exec_module(m); t = eval(sys.argv[2]);"
            " [(m.TABLES[k].clear(), m.TABLES[k].update(v)) for k, v in t.items()]; sys.exit(m.main(sys.argv[3:]))")
    return subprocess.run([sys.executable, "-c", code, str(SCRIPT), repr(TABLES), "--root", str(root), *args],
                          capture_output=True, text=True)


def _snapshot(root: Path) -> dict[Path, bytes]:
    return {p: p.read_bytes() for p in root.rglob("*") if p.is_file() and ".git" not in p.parts}


def test_trainer_and_api_moved_rewritten_and_still_running(tmp_path: Path) -> None:
    root = _tree(tmp_path)
    out = _run(root, "--package", "trainer", "--package", "api")
    assert out.returncode == 0, out.stderr
    assert "trainer: move 2 modules into 2 subpackages" in out.stdout
    assert "api: move 1 modules into 1 subpackages" in out.stdout
    read = lambda rel: (root / rel).read_text()  # noqa: E731
    assert not (root / "trainer/loop.py").exists() and "from trainer.run import loop" in read("trainer/cli/main.py")
    assert "from trainer.cli.main import main" in read("trainer/__main__.py")
    assert "from trainer.run.loop import run" in read("trainer/start_set.py")  # an entry module stays at the root
    assert "from api.jobs.manager import Manager" in read("api/app.py")
    assert read("api/routers/jobs.py").startswith("from api.jobs import manager as jobs\n")
    assert read("api/routers/__init__.py") == "" and '"api.jobs.manager.Manager"' in read("tests/api/test_jobs.py")
    assert read("docs/b.md") == (
        "`uvicorn api.app:create --factory`, api/jobs/manager.py, api/routers/jobs.py, "
        "`python -m trainer.start_set`,\ntrainer/run/loop.py, ``trainer.run.loop.run``, tests/trainer/test_loop.py.\n")
    assert read("checkpoints/y.json") == FILES["checkpoints/y.json"]
    assert read("trainer/__init__.py") == f'"""{rs.ROOT_DOCS["trainer"]}\n"""\n'  # the root's folders
    assert "``jobs/``" in read("api/__init__.py") and "api/__init__.py's docstring" in out.stdout
    init = read("api/jobs/__init__.py")
    assert "``manager``" in init and "import" not in init and "job manager" in init  # the table's docstring
    for args in (["-m", "trainer"], ["-m", "trainer.start_set"], ["-m", "api"]):
        run = subprocess.run([sys.executable, *args], cwd=root, capture_output=True, text=True)
        assert run.returncode == 0, (args, run.stderr)
    again = _run(root, "--package", "trainer", "--allow-dirty")
    assert again.returncode == 2 and "trainer/ is not flat" in again.stderr


def test_every_package_is_checked_before_the_first_change(tmp_path: Path) -> None:
    root = _tree(tmp_path, {"api/extra.py": "X = 1\n"})
    before = _snapshot(root)
    out = _run(root, "--package", "trainer", "--package", "api")
    assert out.returncode == 2 and "api: modules not in the table: extra" in out.stderr
    assert "--map api:OLD=NEW" in out.stderr and "Traceback" not in out.stderr
    assert _snapshot(root) == before and _git(root, "status", "--porcelain") == ""
    mapped = _run(root, "--package", "trainer", "--package", "api", "--map", "api:extra=workers.extra")
    assert mapped.returncode == 0, mapped.stderr
    assert (root / "api/workers/extra.py").is_file() and (root / "trainer/run/loop.py").is_file()


def test_a_move_into_a_kept_subpackage_and_a_bad_map_are_refused(tmp_path: Path) -> None:
    root = _tree(tmp_path)
    with pytest.raises(rs.RestructureError, match="left as it is"):
        rs.plan(root, {"app": "app", "jobs": "routers.manager"}, "api")
    out = _run(root, "--package", "trainer", "--map", "api:x=y")
    assert out.returncode == 2 and "api is not one of the packages run" in out.stderr
    assert _git(root, "status", "--porcelain") == ""


@pytest.mark.parametrize("package", ["trainer", "api"])
def test_the_real_table_covers_the_real_package(package: str) -> None:
    folder = ROOT / package
    if (folder / rs.TABLES[package]["loop" if package == "trainer" else "pool"].split(".")[0]).is_dir():
        pytest.skip(f"{package}/ is already restructured")
    flat = sorted(p.stem for p in folder.glob("*.py") if p.stem not in ("__init__", "__main__"))
    table = rs.TABLES[package]
    assert not [m for m in flat if m not in table], "add to tools/restructure_tables.py"
    assert len(set(table.values())) == len(table)
    sizes: dict[str, int] = {}
    for new in table.values():
        sizes[new.rpartition(".")[0]] = sizes.get(new.rpartition(".")[0], 0) + 1
    assert max(sizes.values()) <= 15, sizes
    rs.plan(ROOT, table, package)  # the checks pass on this tree (api/routers/ kept)


def test_every_documented_trainer_command_stays_at_the_root() -> None:
    """``python -m trainer.m`` in the docs, README and the checkpoints' metadata (not rewritten): m stays."""
    texts = [p.read_text() for p in [ROOT / "README.md", *(ROOT / "docs").glob("*.md")]]
    for path in ROOT.glob("checkpoints*/**/*.json"):
        texts.append(json.dumps(json.loads(path.read_text()).get("metadata", {})))
    named = {m for text in texts for m in re.findall(r"python -m trainer\.([a-z_]+)", text)}
    assert {"start_set", "perf_guide", "perf_certify", "robust_set"} <= named
    moved = {m: rs.TABLES["trainer"].get(m) for m in named if rs.TABLES["trainer"].get(m, m) != m}
    assert not moved, f"documented commands whose module would move: {moved}"


def test_the_architecture_names_the_trainer_and_api_folders_the_script_makes() -> None:
    """docs/architecture.md's trainer/api section names every module of the tree the script makes, and each
    ``trainer/...py`` or ``api/...py`` path in it is a file of that tree (flat tree: a table target)."""
    text = (ROOT / "docs" / "architecture.md").read_text()
    section = text.split("## The trainer's and the service's folders", 1)[1].split("## Adding", 1)[0]
    listed = set(re.findall(r"`([a-z_]+)`", section))
    for package in ("trainer", "api"):
        table = rs.TABLES[package]
        named = set(re.findall(rf"(?<![\w/]){package}/[a-z_/]+\.py", text))
        restructured = (ROOT / package / table["pool" if package == "api" else "loop"].split(".")[0]).is_dir()
        if restructured:
            assert not [p for p in named if not (ROOT / p).is_file()]
            modules = {p.stem for p in (ROOT / package).rglob("*.py") if p.stem != "__init__"}
        else:
            made = {f"{package}/" + new.replace(".", "/") + ".py" for new in table.values()}
            made |= {str(p.relative_to(ROOT)) for p in (ROOT / package).rglob("*.py")
                     if table.get(p.stem, p.stem) == p.stem or p.parent.name != package}  # files that stay
            assert named <= made, sorted(named - made)
            modules = {table[p.stem].rsplit(".", 1)[-1] for p in (ROOT / package).glob("*.py") if p.stem in table}
            modules |= {p.stem for p in (ROOT / package).glob("*/*.py") if p.stem != "__init__"}
        assert modules <= listed, f"add to docs/architecture.md's trainer/api table: {sorted(modules - listed)}"
