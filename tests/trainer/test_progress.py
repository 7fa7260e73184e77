"""Progress on stderr: a few plain lines when it is not a terminal (no bar fragments), a bar otherwise."""

from __future__ import annotations

import io

from tests.trainer.test_history import _record
from trainer.progress import ProgressDisplay


def test_plain_lines_when_not_a_terminal():
    stream = io.StringIO()
    display = ProgressDisplay(50, stream=stream)
    assert display.tty is False
    for e in range(1, 38):
        unavailable = e == 13
        status = ("unavailable", None, None) if unavailable else ("violated", 1e-3, 1e-3)
        display(_record(e, ("verified", -1.0, 1e-6), status, verified=e in (7, 37)))
    display.close()
    lines = stream.getvalue().splitlines()
    episodes = [int(line.split()[1]) for line in lines]
    assert episodes == [1, 5, 7, 10, 13, 15, 20, 25, 30, 35, 37]  # first, every 5th of 50, notable, last
    assert "\r" not in stream.getvalue() and "%" not in stream.getvalue()
    assert lines[-1].endswith("VERIFIED") and "unavailable" in lines[4]


def test_the_last_episode_is_printed_once():
    stream = io.StringIO()
    display = ProgressDisplay(50, stream=stream)
    for e in (1, 2, 3):
        display(_record(e, ("verified", -1.0, 1e-6), ("violated", 1e-3, 1e-3)))
    display.close()
    assert [line.split()[1] for line in stream.getvalue().splitlines()] == ["1", "3"]
    stream = io.StringIO()
    display = ProgressDisplay(50, stream=stream)
    for e in range(1, 6):
        display(_record(e, ("verified", -1.0, 1e-6), ("violated", 1e-3, 1e-3)))
    display.close()
    assert [line.split()[1] for line in stream.getvalue().splitlines()] == ["1", "5"]


def test_a_bar_on_a_terminal_completes_when_the_run_converges_early():
    stream = io.StringIO()
    display = ProgressDisplay(50, stream=stream, tty=True)
    display(_record(1, ("verified", -1.0, 1e-6), ("violated", 1e-3, 1e-3)))
    display(_record(2, ("verified", -1.0, 1e-6), ("verified", -1e-3, 1e-6), verified=True))
    display.close()
    assert "100%" in stream.getvalue() and "2/2" in stream.getvalue()
