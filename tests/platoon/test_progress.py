"""platoon.progress: a bar on a terminal, a few plain lines in a log (stderr not a terminal)."""

from __future__ import annotations

import io
import subprocess
import sys
from pathlib import Path

import pytest

from platoon.progress import StepProgress


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_plain_lines_when_not_a_terminal() -> None:
    stream = io.StringIO()
    with StepProgress(600, "dmpc on paper-100", stream=stream, quiet_s=0.0) as bar:
        for _ in range(600):
            bar.update()
    lines = stream.getvalue().splitlines()
    assert [line.split(",")[0] for line in lines] == [
        f"dmpc on paper-100: {n}/600 steps ({p}%)" for n, p in ((150, 25), (300, 50), (450, 75), (600, 100))]
    assert "\r" not in stream.getvalue()


def test_a_fast_run_writes_only_its_last_line() -> None:
    stream = io.StringIO()
    with StepProgress(7, "linear on braking", stream=stream, quiet_s=60.0) as bar:
        bar.update(3)
        bar.update(4)
        bar.update()  # past the end: counted as done, no second line
    assert stream.getvalue().splitlines()[0].startswith("linear on braking: 7/7 steps (100%), ")
    assert stream.getvalue().count("\n") == 1


def test_bar_on_a_terminal_and_silence_when_disabled() -> None:
    tty = _Terminal()
    with StepProgress(50, "x", stream=tty) as bar:
        for _ in range(50):
            bar.update()
    assert "\r" in tty.getvalue() and "/50 [" in tty.getvalue() and "(100%)" not in tty.getvalue()
    off = io.StringIO()
    with StepProgress(50, "x", enabled=False, stream=off) as bar:
        bar.update(50)
    assert off.getvalue() == ""


@pytest.mark.slow
def test_evaluate_logs_plain_progress_lines_to_a_file(tmp_path: Path) -> None:
    """stderr redirected to a file: whole lines that reach 100%, no bar fragments."""
    err = tmp_path / "stderr.log"
    with err.open("w") as f:
        proc = subprocess.run(
            [sys.executable, "-m", "platoon", "evaluate", "--controllers", "linear,dmpc", "--scenario",
             "hardware-5", "--vehicles", "3", "--duration", "5", "--horizon", "10", "--trials", "2",
             "--no-plots", "--out", str(tmp_path / "out")],
            stdout=subprocess.PIPE, stderr=f, text=True, timeout=120, check=False)
    assert proc.returncode == 0
    text = err.read_text()
    assert "\r" not in text and "%|" not in text
    for name in ("linear", "dmpc"):
        assert f"{name} on hardware-5: 50/50 steps (100%)" in text
