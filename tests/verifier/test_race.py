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


def test_a_side_without_tasks_yet_gives_no_bound():
    """The race's progress (``ProgressReporter``): a side that has registered no task yet proves nothing, so the
    reported bound is the other side's, never -inf (measured under load before the fix: ``best_bound = -inf``
    beside a confirmed violation of 8e-4, tests/verifier/test_progress.py)."""
    import time

    import numpy as np

    from verifier.compiled.problem import Problem
    from verifier.model.known_cases import platoon_case
    from verifier.options import VerifyOptions
    from verifier.solvers.subproblem import BoxTask
    from verifier.strategies.driver import Driver, ProgressReporter

    problem = Problem.from_certificate(platoon_case(1, False).certificate)
    seen = []
    reporter = ProgressReporter("decrease", time.perf_counter(), seen.append)
    started = Driver(problem, "decrease", VerifyOptions(), time.perf_counter(), reporter)
    waiting = Driver(problem, "decrease", VerifyOptions(), time.perf_counter(), reporter)
    assert waiting.condition_bound() == np.inf
    reporter.report()  # no side has a task: nothing known
    assert seen[-1].best_bound is None
    task = BoxTask(problem.lower, problem.upper)
    started.register([task])
    reporter.report()
    interval = problem.violation_bound("decrease", problem.lower, problem.upper)
    assert seen[-1].best_bound == interval and np.isfinite(interval)
