"""The shared state of one condition's sub-problems, and the executors that feed it.

A ``Driver`` owns one condition's best violation, cutoffs, bounds and verdict inputs; ``run_threads``
solves its tasks (``verifier.solvers.subproblem.solve_box``) in threads (HiGHS releases the GIL),
``verifier.solvers.ray_executor.run_ray`` on a Ray cluster, and ``race`` runs the whole box against the
faces/slabs (``first_conclusive``: the thread race, also the level-set plan's between its two outer boxes).
``ProgressReporter`` is what the user hears meanwhile.  The verdict is drawn from a
driver by ``verifier.strategies.monolithic``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from typing import TypeVar

import numpy as np

from verifier.compiled.problem import Problem
from verifier.kinds import Condition
from verifier.options import ProgressCallback, VerifyOptions
from verifier.progress import Progress
from verifier.solvers.highs_backend import ProgressHook
from verifier.solvers.subproblem import BoxOutcome, BoxTask, solve_box
from verifier.strategies.attack import AttackResult

T = TypeVar("T")
log = logging.getLogger(__name__)


class ProgressReporter:
    """What the user hears about one condition while it runs (the terminal line, the service's job progress).

    ``best_violation``: the largest float64-CONFIRMED violation (> 0) so far, or None: a solver incumbent
    is never reported before its re-check.  ``best_bound``: an upper bound on the violation valid for the
    whole condition (the max over its sub-problems of their current bounds; in a race, the smaller of the
    two sides'), reported non-increasing: each report is the min of all valid bounds seen so far.
    """

    def __init__(self, condition: Condition, started: float, callback: ProgressCallback | None):
        self.condition, self.started, self.callback = condition, started, callback
        self.drivers: list[Driver] = []
        self.best_bound: float | None = None
        self.lock = threading.Lock()

    def report(self) -> None:
        if self.callback is None:
            return
        with self.lock:
            bound = min(d.condition_bound() for d in self.drivers)
            if bound < np.inf:  # inf: no side has a task yet (nothing is known)
                self.best_bound = bound if self.best_bound is None else min(self.best_bound, bound)
            violation = max(d.best_violation for d in self.drivers)
            nodes = sum(d.nodes + d.nodes_in_flight() for d in self.drivers)
            progress = Progress(self.condition, time.perf_counter() - self.started, self.best_bound,
                                violation if violation > 0.0 else None, nodes)
        self.callback(progress)


class Driver:
    """The shared state of one condition's sub-problems: best violation, cutoffs, bounds, verdict inputs.

    Executors call ``cutoff()`` and ``time_left()`` when they start a task and ``record()`` with its
    outcome (from any thread); ``stop`` is set once a counterexample is confirmed in prove mode.  Every
    task known to the driver has a valid bound at all times: its interval (IBP) bound when registered,
    then the solver's dual bounds as they improve, then its outcome's bound (halves inherit the parent's).
    """

    def __init__(self, problem: Problem, condition: Condition, options: VerifyOptions, started: float,
                 reporter: ProgressReporter | None = None, found: AttackResult | None = None):
        self.problem, self.condition, self.options, self.started = problem, condition, options, started
        limit = options.search.time_limit_s
        self.deadline = None if limit is None else started + limit
        self.best_violation = -np.inf
        self.best_point: np.ndarray | None = None
        if found is not None and found.point is not None:  # the attack's point: a float64-checked incumbent
            self.best_violation, self.best_point = found.violation, found.point
        self.stop = threading.Event()
        self.lock = threading.Lock()
        self.nodes = self.binaries = self.splits = self.solved = 0
        self.open: dict[int, float] = {}
        self.in_flight: dict[int, int] = {}
        self.bounds: list[float] = []
        self.proven: list[bool] = []
        self.notes: list[str] = []
        self.reporter = reporter or ProgressReporter(condition, started, None)
        self.reporter.drivers.append(self)

    def register(self, tasks: tuple[BoxTask, ...] | list[BoxTask], inherited: float | None = None) -> None:
        """Tasks that will be solved: each starts with its interval bound (or ``inherited``, if tighter)."""
        with self.lock:
            for t in tasks:
                b = self.problem.violation_bound(self.condition, t.lower, t.upper)
                self.open[id(t)] = b if inherited is None else min(b, inherited)

    def condition_bound(self) -> float:
        """An upper bound on the violation over the whole region: max over closed and open sub-problems; inf
        before any task is registered (a race's side that has not started yet proves nothing: with -inf there,
        measured under load, the progress reported ``best_bound = -inf`` beside a confirmed violation of 8e-4)."""
        with self.lock:
            return max([*self.bounds, *self.open.values()], default=np.inf)

    def nodes_in_flight(self) -> int:
        with self.lock:
            return sum(self.in_flight.values())

    def cutoff(self) -> float | None:
        """Prove mode: the tolerance; worst mode: a sub-problem only needs to beat the best so far."""
        if not self.options.search.cutoff:
            return None
        tol = self.options.claim.tolerance
        with self.lock:
            return tol if self.options.claim.mode == "prove" else max(tol, self.best_violation)

    def time_left(self) -> float | None:
        return None if self.deadline is None else max(self.deadline - time.perf_counter(), 1e-3)

    def out_of_time(self) -> bool:
        return self.deadline is not None and time.perf_counter() >= self.deadline

    def skipped(self, task: BoxTask) -> None:
        """A task not run (the search stopped or the time ran out): it proves nothing; its bound stays."""
        with self.lock:
            self.bounds.append(self.open.pop(id(task), np.inf))
            self.proven.append(False)

    def record(self, outcome: BoxOutcome, task: BoxTask) -> tuple[BoxTask, ...]:
        """Merge one outcome; returns the tasks it asks for instead (its halves), if any."""
        with self.lock:
            self.solved += 1
            self.nodes += outcome.nodes
            self.binaries += outcome.binaries
            self.notes.extend(outcome.notes)
            self.in_flight.pop(id(task), None)
            before = self.open.pop(id(task), np.inf)
            bound = before if outcome.upper_bound is None else min(before, outcome.upper_bound)
            if outcome.violation is not None and outcome.violation > self.best_violation:
                self.best_violation, self.best_point = outcome.violation, outcome.point
        if outcome.children:
            with self.lock:
                self.splits += 1
            self.register(outcome.children, inherited=bound)
            return outcome.children
        with self.lock:
            self.bounds.append(bound)
            self.proven.append(outcome.proven)
        if self.options.claim.mode == "prove" and outcome.violation is not None and outcome.violation > 0.0:
            self.stop.set()
        self.reporter.report()
        return ()

    def task_progress(self, task: BoxTask) -> ProgressHook:
        """The solver's progress hook for ``task``: its dual bound tightens the task's bound."""
        key = id(task)

        def hook(bound: float | None, best: float | None, nodes: int, elapsed: float) -> None:
            with self.lock:
                self.in_flight[key] = nodes
                if bound is not None and key in self.open:
                    self.open[key] = min(self.open[key], bound)
            self.reporter.report()

        return hook

    def run(self, task: BoxTask) -> tuple[BoxTask, ...]:
        """Solve one task in this process (threads executor)."""
        if self.stop.is_set() or self.out_of_time():
            if self.out_of_time():
                with self.lock:
                    self.notes.append("time limit reached")
            self.skipped(task)
            return ()
        hook = self.task_progress(task) if self.reporter.callback is not None else None
        with self.lock:
            start = self.best_point if self.options.claim.mode == "worst" else None
        outcome = solve_box(
            self.problem, self.condition, task, self.options, self.cutoff(), self.time_left(), self.stop, hook,
            start,
        )
        return self.record(outcome, task)


def run_threads(driver: Driver, tasks: list[BoxTask], workers: int) -> None:
    """Solve every task, and the halves of those that ran out of their leaf budget, in ``workers`` threads
    (HiGHS releases the GIL, so threads run in parallel)."""
    driver.register(tasks)
    if workers == 1:
        stack = list(reversed(tasks))
        while stack:
            stack.extend(reversed(driver.run(stack.pop())))
        return
    with ThreadPoolExecutor(max_workers=workers) as pool:
        pending = {pool.submit(driver.run, t) for t in tasks}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                pending.update(pool.submit(driver.run, child) for child in fut.result())


def conclusive(driver: Driver) -> bool:
    """A definitive answer: a confirmed counterexample, or every sub-problem proven within tolerance."""
    if driver.best_violation > 0.0:
        return True
    bounds = driver.bounds
    return bool(bounds) and all(driver.proven) and all(
        b is not None and b <= driver.options.claim.tolerance for b in bounds
    )


def first_conclusive(sides: dict[str, tuple[threading.Event, Callable[[], T]]], conclusive: Callable[[T], bool],
                     bound: Callable[[T], float], on_error: Callable[[str, Exception], None] | None = None
                     ) -> tuple[str, T, bool]:
    """Run every side's call at once, one thread each (HiGHS releases the GIL); the first side whose answer is
    ``conclusive`` sets every other side's stop event.  Returns ``(name, answer, concluded)``: the first conclusive
    side, else the one with the smallest ``bound`` (``concluded`` False).  A side that raises gives no answer
    (``on_error(name, exception)`` is told); where no side answered, the first side's exception is re-raised."""
    answers: dict[str, T] = {}
    errors: dict[str, Exception] = {}
    order: list[str] = []
    lock = threading.Lock()

    def go(name: str) -> None:
        try:
            answer = sides[name][1]()
        except Exception as e:  # noqa: BLE001 - kept, and re-raised below unless another side answered
            with lock:
                errors[name] = e
            if on_error is not None:
                on_error(name, e)
            return
        with lock:
            answers[name] = answer
            order.append(name)
            if conclusive(answer):
                for other, (stop, _) in sides.items():
                    if other != name:
                        stop.set()

    threads = [threading.Thread(target=go, args=(name,), daemon=True) for name in sides]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if not answers:
        raise errors[next(iter(sides))]
    won = [n for n in order if conclusive(answers[n])]
    name = won[0] if won else min(answers, key=lambda n: bound(answers[n]))
    return name, answers[name], bool(won)


def race(
    problem: Problem, condition: Condition, options: VerifyOptions, started: float, tasks: list[BoxTask],
    whole: BoxTask, workers: int, reporter: ProgressReporter, found: AttackResult | None,
) -> tuple[Driver, str]:
    """Solve the whole box (one thread) and the faces/slabs (the other threads) at once; the first
    conclusive side stops the other.  Measured: neither dominates (the whole box won on l1-structured
    networks after the binary reductions, the faces on the trained 8-neuron pairs of issue 6)."""
    whole_driver = Driver(problem, condition, options, started, reporter, found)
    faces_driver = Driver(problem, condition, options, started, reporter, found)

    def solved(driver: Driver, side_tasks: list[BoxTask], w: int) -> Callable[[], Driver]:
        def run() -> Driver:
            run_threads(driver, side_tasks, w)
            return driver
        return run

    sides = {"whole box": (whole_driver.stop, solved(whole_driver, [whole], 1)),
             "faces/slabs": (faces_driver.stop, solved(faces_driver, tasks, max(1, workers - 1)))}
    winner, driver, _ = first_conclusive(sides, conclusive, Driver.condition_bound,
                                         lambda name, e: log.warning("the %s side failed: %r", name, e))
    return driver, winner
