"""``verifier.strategies.driver.first_conclusive``: the one thread race of the monolithic strategy (whole box
against faces/slabs) and of the level-set plan (two outer boxes)."""

from __future__ import annotations

import threading

import pytest

from verifier.strategies.driver import first_conclusive


def _waiter(stop: threading.Event, answer: float) -> float:
    """Waits for its stop event (at most 10 s) and answers ``answer``: a side that only ends when stopped."""
    stop.wait(10.0)
    return answer


def test_the_first_conclusive_side_stops_the_other():
    stops = {"slow": threading.Event(), "fast": threading.Event()}
    sides = {"slow": (stops["slow"], lambda: _waiter(stops["slow"], 5.0)),
             "fast": (stops["fast"], lambda: -1.0)}
    name, answer, concluded = first_conclusive(sides, lambda a: a < 0.0, lambda a: a)
    assert (name, answer, concluded) == ("fast", -1.0, True)
    assert stops["slow"].is_set() and not stops["fast"].is_set()


def test_without_a_conclusive_side_the_smaller_bound_wins():
    sides = {"a": (threading.Event(), lambda: 3.0), "b": (threading.Event(), lambda: 2.0)}
    assert first_conclusive(sides, lambda a: False, lambda a: a) == ("b", 2.0, False)


def test_a_failing_side_is_reported_and_the_other_answers():
    told: list[tuple[str, str]] = []

    def boom() -> float:
        raise RuntimeError("no model")

    sides = {"broken": (threading.Event(), boom), "fine": (threading.Event(), lambda: 1.0)}
    name, answer, concluded = first_conclusive(sides, lambda a: False, lambda a: a,
                                               lambda n, e: told.append((n, str(e))))
    assert (name, answer, concluded) == ("fine", 1.0, False)
    assert told == [("broken", "no model")]


def test_when_every_side_fails_the_first_sides_error_is_raised():
    def fail(message: str):
        def run() -> float:
            raise ValueError(message)
        return run

    sides = {"first": (threading.Event(), fail("first")), "second": (threading.Event(), fail("second"))}
    with pytest.raises(ValueError, match="^first$"):
        first_conclusive(sides, lambda a: True, lambda a: a)
