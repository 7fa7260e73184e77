"""The reproducible set-up: the README's quickstart, `.ci/run` and the lock file agree with each other."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _quickstart() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Quickstart", 1)[1]
    block = section.split("```", 2)[1]
    return [line.strip() for line in block.strip().splitlines()]


def _locked() -> dict[str, str]:
    pins: dict[str, str] = {}
    for line in (ROOT / "requirements.lock").read_text().splitlines():
        match = re.match(r"^([A-Za-z0-9_.\-]+)==(\S+)", line)
        if match:
            pins[re.sub(r"[-_.]+", "-", match.group(1)).lower()] = match.group(2)
    return pins


def _requirement_name(spec: str) -> str:
    return re.sub(r"[-_.]+", "-", re.split(r"[<>=!~\[; ]", spec, maxsplit=1)[0]).lower()


def test_quickstart_is_two_commands_install_then_tests():
    install, tests = _quickstart()
    assert "venv" in install and "-c requirements.lock" in install and "verifier check checkpoints/" in install
    assert tests == "python -m pytest -q"


def test_ci_runs_the_readme_test_command_in_a_fresh_venv():
    script = (ROOT / ".ci" / "run").read_text().splitlines()
    _, tests = _quickstart()
    assert tests in [line.strip() for line in script]
    assert any("-m venv" in line for line in script) and any("rm -rf" in line for line in script)
    assert any("-c requirements.lock" in line for line in script)


def test_lock_pins_every_dependency_and_the_cpu_torch():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    specs = list(project["dependencies"])
    for name, extra in project["optional-dependencies"].items():
        specs += [s for s in extra if not s.startswith(project["name"])]
        assert name
    pins = _locked()
    missing = sorted({_requirement_name(s) for s in specs} - set(pins))
    assert not missing, f"requirements.lock lacks {missing}: regenerate it (README, Development)"
    assert pins["torch"].endswith("+cpu")


def test_no_hand_pinned_versions_outside_the_lock():
    for path in [ROOT / "docker" / "Dockerfile", ROOT / ".ci" / "run", ROOT / ".github" / "workflows" / "ci.yml"]:
        text = path.read_text()
        assert not re.search(r"[A-Za-z]==\d", text), f"{path.name} pins a version by hand; use requirements.lock"
        assert "constraints.txt" not in text


def test_ci_runs_the_fast_suite_and_then_the_slow_tests():
    """Issue 32 item 8: the README's command is the fast suite (pyproject deselects ``slow``), and ``.ci/run``
    runs exactly it and the slow tests, so nothing is lost; the slow run fails CI on any failure but
    pytest's 5 (no test selected)."""
    addopts = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]["addopts"]
    assert '-m "not slow"' in addopts
    script = (ROOT / ".ci" / "run").read_text()
    runs = [line.strip() for line in script.splitlines() if line.strip().startswith("python -m pytest")]
    _, tests = _quickstart()
    assert runs == [tests, f"{tests} -m slow || status=$?"]
    assert 'if [ "$status" -ne 0 ] && [ "$status" -ne 5 ]; then' in script
