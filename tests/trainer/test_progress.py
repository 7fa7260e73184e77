"""Progress on stderr: a few plain lines when it is not a terminal (no bar fragments), a bar otherwise."""

from __future__ import annotations

import io

import pytest

from tests.trainer.test_history import _record
from trainer.run.progress import ProgressDisplay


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


@pytest.mark.slow
def test_an_unknown_episode_says_why():
    """Issue 21 item 9: the separable trainer's "dec unknown" line gave no reason (the CSV had it)."""
    from dataclasses import replace

    from trainer.forms.separable_form import failed_note
    from trainer.run.progress import describe
    from verifier.results import ConditionResult, PartResult, Status, VerificationReport

    def part(name: str, status: Status, message: str = "") -> PartResult:
        return PartResult(name=name, kind="pair", vehicles=[2], status=status, tolerance=1e-6, message=message)

    report = VerificationReport(verified=False, conditions={"decrease": ConditionResult(
        status=Status.UNKNOWN, solve_time_s=1.0, mode="prove", tolerance=1e-6,
        parts=[part("pair 1", Status.VERIFIED), part("pair 2", Status.UNKNOWN, "time limit reached"),
               part("pair 3", Status.VIOLATED)])})
    note = failed_note(2, report)
    assert note == "2 pair MILPs failed (pair 2: unknown, time limit; pair 3: violated)"
    r = replace(_record(4, ("verified", None, 1e-6), ("unknown", None, None)), note=note)
    assert describe(r).endswith(f"dec unknown verifier 0.0s wall 0s ({note})")
    assert "(" not in describe(_record(5, ("verified", None, 1e-6), ("verified", None, 1e-6)))
