"""docs/architecture.md describes the tree as it is (issue 35): every module of ``verifier``, ``trainer`` and
``api`` is named in its folder tables, and every ``verifier/...py``, ``trainer/...py`` or ``api/...py`` path it
names is a file of the repository."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = (ROOT / "docs" / "architecture.md").read_text()
SECTIONS = {"verifier": ("## The folders", "## Where"),
            "trainer": ("## The trainer's and the service's folders", "## Adding"),
            "api": ("## The trainer's and the service's folders", "## Adding")}


def _section(package: str) -> str:
    start, end = SECTIONS[package]
    return DOC.split(start, 1)[1].split(end, 1)[0]


@pytest.mark.parametrize("package", sorted(SECTIONS))
def test_every_module_is_in_the_folder_table(package: str) -> None:
    listed = set(re.findall(r"`([a-z_]+)`", _section(package)))
    modules = {p.stem for p in (ROOT / package).rglob("*.py") if p.stem != "__init__"}
    assert modules <= listed, f"add to docs/architecture.md's {package} folder table: {sorted(modules - listed)}"


@pytest.mark.parametrize("package", sorted(SECTIONS))
def test_every_path_named_is_a_file(package: str) -> None:
    named = set(re.findall(rf"(?<![\w/]){package}/[a-z_/]+\.py", DOC))
    missing = sorted(p for p in named if not (ROOT / p).is_file())
    assert not missing, f"docs/architecture.md names files that do not exist: {missing}"
