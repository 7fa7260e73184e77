"""The verifier's entry point: a certificate in, a typed ``VerificationReport`` out.

For each condition: plan the sub-boxes (``verifier.splitting``), build each MILP
(``verifier.conditions``), solve them with HiGHS (``verifier.highs_backend``), in parallel threads
(HiGHS releases the GIL) or on a Ray cluster (``verifier.ray_executor``), and re-evaluate every solver point in float64
(``verifier.problem``).  The verdict rules:

* ``violated``: some point's float64 re-evaluated violation is > 0 (a refutation, whatever the solver
  status);
* ``verified``: every sub-problem ended proven (optimal, or infeasible under the cutoff) with its
  proven upper bound <= ``tolerance``; never from a time limit;
* ``unknown``: anything else, with the best bound and best point so far.

Where V's values spread over so many decades that the face/slab plan's tolerance cannot keep the proven
eps within ``max_eps_loss`` (its cap below ``MIN_TOLERANCE``), positivity is proven by the block-box plan
and the decrease on the homogeneous hole by the level-set plan (``verifier.level_set``), with tolerances
relative to eps1 on each face, resp. to V on a level set; the same verdict rules apply.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

import numpy as np

from verifier.attack import AttackResult, attack, polish
from verifier.block_box import block_box_claim, positivity_result
from verifier.certificate import Certificate, SeparableLyapunov
from verifier.claim_stage import settle
from verifier.claims import MIN_TOLERANCE, decrease_claim, positivity_claim, smallest_nonzero_bound
from verifier.compositional import expand
from verifier.compositional_verify import verify_compositional
from verifier.highs_backend import MIP_ABS_GAP, MIP_FEASIBILITY_TOL, ProgressHook
from verifier.level_set import level_set_claim, level_set_result
from verifier.options import CONDITIONS, Condition, ProgressCallback, VerifyOptions
from verifier.problem import Problem
from verifier.ray_executor import run_ray
from verifier.results import ConditionResult, Progress, RegionOfAttraction, Status, VerificationReport
from verifier.roa import region_of_attraction
from verifier.scaling import Units, normalise, normalised
from verifier.splitting import SplitPlan, plan_split
from verifier.start_set import with_start_set
from verifier.sublevel import sublevel_conditions, sublevel_region
from verifier.subproblem import BoxOutcome, BoxTask, plan_tasks, solve_box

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
        """An upper bound on the violation over the whole region: max over closed and open sub-problems."""
        with self.lock:
            return max([*self.bounds, *self.open.values()], default=-np.inf)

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


def _race(
    problem: Problem, condition: Condition, options: VerifyOptions, started: float, tasks: list[BoxTask],
    whole: BoxTask, workers: int, reporter: ProgressReporter, found: AttackResult | None,
) -> tuple[Driver, str]:
    """Solve the whole box (one thread) and the faces/slabs (the other threads) at once; the first
    conclusive side stops the other.  Measured: neither dominates (the whole box won on l1-structured
    networks after the binary reductions, the faces on the trained 8-neuron pairs of issue 6)."""
    sides = {"whole box": (Driver(problem, condition, options, started, reporter, found), [whole], 1),
             "faces/slabs": (Driver(problem, condition, options, started, reporter, found), tasks,
                             max(1, workers - 1))}
    finished: list[str] = []
    lock = threading.Lock()

    def go(name: str) -> None:
        driver, side_tasks, w = sides[name]
        run_threads(driver, side_tasks, w)
        with lock:
            finished.append(name)
            if conclusive(driver):
                for other, (d, _, _) in sides.items():
                    if other != name:
                        d.stop.set()

    threads = [threading.Thread(target=go, args=(name,), daemon=True) for name in sides]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    winner = next((n for n in finished if conclusive(sides[n][0])), None)
    if winner is None:  # neither side concluded: keep the one with the tighter valid bound
        winner = min(sides, key=lambda n: sides[n][0].condition_bound())
    return sides[winner][0], winner


def _attack(problem: Problem, condition: Condition, options: VerifyOptions, started: float) -> AttackResult | None:
    """The attack on the whole region (``verifier.attack``) within ``attack_time_s`` (a quarter of the time
    limit at most): prove mode one round of sampling and PGD; worst mode rounds of sampling and PGD (at
    most 40% of the budget, until two rounds in a row find nothing better), then, where that found a
    violation, the neighbourhood MILPs (``polish``) to improve it."""
    budget = options.search.attack_time_s
    if options.search.time_limit_s is not None:
        budget = min(budget, 0.25 * options.search.time_limit_s)
    if not budget > 0.0:
        return None
    lower, upper = problem.lower, problem.upper
    progress = options.execution.progress

    def improved(violation: float) -> None:
        if progress is not None and violation > 0.0:  # a float64-confirmed violation, as Progress reports
            progress(Progress(condition, time.perf_counter() - started, None, violation, 0))

    if options.claim.mode == "prove":  # one round: a certificate that holds should not pay for the search
        return attack(problem, condition, lower, upper, budget, stop_at_violation=True, rounds=1,
                      on_improve=improved)
    found = attack(problem, condition, lower, upper, 0.4 * budget, patience=2, on_improve=improved)
    if not found.violation > 0.0:  # nothing to improve: the MILPs decide
        return found
    return polish(problem, condition, found, lower, upper, budget - (time.perf_counter() - started), improved)


def verify_condition(problem: Problem, condition: Condition, options: VerifyOptions,
                     units: Units | None = None, eps1_proven: float | None = None) -> ConditionResult:
    """Verify one condition on the problem's region (see the module doc for the verdict rules).

    The MILPs are solved in the units ``units`` (default ``verifier.scaling.normalised``: box and V of
    size about 1; given units must be exact for ``problem``); the result is in the problem's own units.
    ``eps1_proven``: the eps1 that positivity was proven with in this run, which lets a verified decrease
    state its claim as a rate (``verifier.claims``).
    """
    started = time.perf_counter()
    original = problem
    if units is None:
        units, problem = normalised(original)
    else:
        problem = normalise(original, units)
    if options.execution.progress is not None and units.v_scale != 1.0:
        options = options.replace(progress=_in_v_units(options.execution.progress, units.v_scale))
    claim, search, execution = options.claim, options.search, options.execution
    found = _attack(problem, condition, options, started)
    if claim.mode == "prove" and found is not None and found.violation > 0.0:
        return _in_units(original, condition, units, ConditionResult(
            status=Status.VIOLATED, max_violation=found.violation, counterexample=[float(v) for v in found.point],
            mode=claim.mode, tolerance=claim.tolerance, solve_time_s=time.perf_counter() - started,
            subproblems=0, bounds=options.encoding.bounds,
            message=(f"a counterexample found by the attack (sampling + projected gradient, {found.evaluations} "
                     f"evaluations in {found.time_s:.2f} s); no MILP solved"),
        ), None)
    deadline = None if search.time_limit_s is None else started + search.time_limit_s
    plan = plan_split(problem, condition, options.encoding.bounds, search.split != "none", deadline)
    tolerance = _claim_tolerance(original, condition, options, units, plan.scale, eps1_proven)
    level_tol = max(min(claim.tolerance, 0.5 * claim.max_eps_loss * original.eps2), MIN_TOLERANCE)
    if tolerance < claim.tolerance:
        options = options.replace(tolerance=tolerance)
        claim = options.claim
    workers = execution.workers or (os.cpu_count() or 1)
    cap = _rate_cap(original, condition, options, units, plan.scale, None)
    if condition == "positivity" and plan.kind == "faces" and cap is not None and 0.0 < cap < MIN_TOLERANCE:
        result, delta = positivity_result(problem, options, started)
        result = _in_units(original, condition, units, result, None)
        if result.status is Status.VERIFIED and delta is not None:
            delta = math.nextafter(delta * units.v_scale / units.x_scale, math.inf) if delta > 0.0 else 0.0
            result = result.model_copy(update={"proven": block_box_claim(original, delta, result.upper_bound or 0.0)})
        return result
    if _needs_level_set(original, condition, options, units, plan, eps1_proven):
        assert eps1_proven is not None
        return _level_set(original, problem, units, plan, options, eps1_proven, level_tol, found, started, workers)
    tasks = plan_tasks(plan)  # the largest boxes first: they hold the hardest sub-problems
    race_note = ""
    reporter = ProgressReporter(condition, started, execution.progress)
    if execution.ray_address is not None:
        shared = Driver(problem, condition, options, started, reporter, found)
        run_ray(shared, tasks, execution.ray_address)
    elif search.split == "auto" and plan.kind in ("faces", "slabs") and workers > 1:
        lower, upper = problem.lower, problem.upper
        shared, winner = _race(problem, condition, options, started, tasks, BoxTask(lower, upper), workers,
                               reporter, found)
        outcome = "finished first" if conclusive(shared) else "had the tighter bound"
        race_note = f"; raced the whole box against the {plan.kind}: {winner} {outcome}"
        if winner == "whole box":
            plan = SplitPlan([(lower, upper)], "whole", plan.scale, plan.reason)
    else:
        shared = Driver(problem, condition, options, started, reporter, found)
        run_threads(shared, tasks, workers)
    if found is not None and found.point is not None:
        by = "the attack" if shared.best_point is found.point else "the MILP"
        race_note += (f"; attack: best {found.violation * units.v_scale:.6g} in {found.time_s:.2f} s "
                      f"({found.evaluations} evaluations), best point from {by}")
    result = _result(shared, plan, race_note, time.perf_counter() - started, units.v_scale)
    return _in_units(original, condition, units, result, (plan.scale, eps1_proven))


def _result(shared: Driver, plan: SplitPlan, race_note: str, elapsed: float, v_scale: float) -> ConditionResult:
    """The verdict of one condition from its driver (see the module doc for the rules), in the units the
    driver solved in (``v_scale``: V's unit there, for the message)."""
    options = shared.options
    claim, search = options.claim, options.search
    tol = claim.tolerance
    point = None if shared.best_point is None else [float(v) for v in shared.best_point]
    value = None if shared.best_point is None else float(shared.best_violation)
    violated = value is not None and value > 0.0
    upper = max(shared.bounds) if shared.bounds else None
    upper = None if upper is None or not np.isfinite(upper) else float(upper)
    common = dict(
        mode=claim.mode, tolerance=tol, binaries=shared.binaries, nodes=shared.nodes,
        subproblems=shared.solved, bounds=options.encoding.bounds, solve_time_s=elapsed, max_violation=value,
        upper_bound=upper, counterexample=point if violated else None, worst_point=None if violated else point,
    )
    split_note = f"{plan.kind}: {plan.reason}{race_note}"
    if shared.splits:
        split_note += f"; {shared.splits} sub-boxes split in halves after {search.split_after_s:g} s each"
    if violated:
        worst = claim.mode == "worst" and all(shared.proven)
        msg = "worst case (proven)" if worst else "a counterexample (not proven worst)"
        return ConditionResult(status=Status.VIOLATED, message=f"{msg}; {split_note}", **common)
    if all(shared.proven) and upper is not None and upper <= tol:
        return ConditionResult(
            status=Status.VERIFIED,
            message=(
                f"proven max violation <= {tol:g} x V's scale {v_scale:g} (HiGHS mip_abs_gap "
                f"{MIP_ABS_GAP:g}, feasibility tolerance {MIP_FEASIBILITY_TOL:g}, in units where the box and V "
                f"are about 1); {split_note}"
            ),
            **common,
        )
    notes = list(dict.fromkeys(shared.notes))
    ran_out = "time_limit" if shared.out_of_time() or "time limit reached" in notes else None
    if ran_out:
        notes = [n for n in notes if n != "time limit reached"]
        bound = "no bound" if upper is None else f"best valid bound {upper * v_scale:.3g}"  # V's units
        notes.insert(0, f"time limit of {search.time_limit_s:g} s reached ({bound}, {shared.solved} "
                        f"sub-problems solved)")
    text = "; ".join(notes) or "not proven"
    return ConditionResult(status=Status.UNKNOWN, message=f"{text}; {split_note}", ran_out=ran_out, **common)




def _level_set(original: Problem, problem: Problem, units: Units, plan: SplitPlan, options: VerifyOptions,
               eps1_proven: float, rel_tol: float, found: AttackResult | None, started: float,
               workers: int) -> ConditionResult:
    """The decrease by the level-set plan (``verifier.level_set.level_set_result``) on the hole ``plan.scale *
    region``, and, where ``plan.scale < 1``, by today's plan on ``plan.boxes`` (the slabs, or the whole box
    where the hole is too small for slabs to pay), which cover the region outside the hole's interior."""
    reporter = ProgressReporter("decrease", started, options.execution.progress)
    outside = Driver(problem, "decrease", options, started, reporter, found)
    if plan.scale < 1.0:
        run_threads(outside, plan_tasks(plan), workers)
    result, claim_args = level_set_result(original, problem, units.x_scale, units.v_scale, plan, options,
                                          eps1_proven, rel_tol, outside, started)
    result = _in_units(original, "decrease", units, result, None)
    if result.status is Status.VERIFIED and claim_args is not None:
        result = result.model_copy(update={"proven": level_set_claim(*claim_args, result.upper_bound or 0.0)})
    return result


def _rate_cap(original: Problem, condition: Condition, options: VerifyOptions, units: Units, hole_scale: float,
              eps1_proven: float | None) -> float | None:
    """The tolerance (normalised units) that keeps the derived rate within half of ``max_eps_loss`` of the
    stated eps (see ``_claim_tolerance``); None where no rate can be derived."""
    r = smallest_nonzero_bound(original)
    if original.lyapunov.has_bias or not r > 0.0:
        return None
    loss = 0.5 * options.claim.max_eps_loss  # half: the claim's rounding (verifier.claims) stays inside
    if condition == "positivity":
        return loss * original.eps1 * r / units.v_scale
    if eps1_proven is not None and eps1_proven > 0.0 and hole_scale > 0.0:
        return loss * original.eps2 * hole_scale * eps1_proven * r / units.v_scale
    return None


def _needs_level_set(original: Problem, condition: Condition, options: VerifyOptions, units: Units,
                     plan: SplitPlan, eps1_proven: float | None) -> bool:
    """The decrease on a homogeneous hole whose rate cap falls below ``MIN_TOLERANCE``: the face/slab plan
    could not keep the proven eps2 within ``max_eps_loss``, the level-set plan (``verifier.level_set``) can."""
    if condition != "decrease" or not plan.scale > 0.0 or not original.eps2 > 0.0:
        return False
    cap = _rate_cap(original, condition, options, units, plan.scale, eps1_proven)
    return cap is not None and cap < MIN_TOLERANCE


def _claim_tolerance(original: Problem, condition: Condition, options: VerifyOptions, units: Units,
                     hole_scale: float, eps1_proven: float | None) -> float:
    """The tolerance (normalised units) that keeps a verified claim within ``max_eps_loss`` of the stated one.

    ``verifier.claims`` turns a proven bound ``ub`` into eps lowered by ``ub / r`` (positivity) or
    ``ub / (hole_scale eps1' r)`` (decrease); asking the MILP for ``ub <= max_eps_loss eps1 r / 2`` (resp.
    ``max_eps_loss eps2 hole_scale eps1' r / 2``) makes that loss at most half of ``max_eps_loss eps``.
    The result is the smaller of this and ``options.claim.tolerance``, never below ``MIN_TOLERANCE``;
    where no rate can be derived the tolerance is unchanged."""
    tol = options.claim.tolerance
    cap = _rate_cap(original, condition, options, units, hole_scale, eps1_proven)
    return tol if cap is None else min(tol, max(cap, MIN_TOLERANCE))


def _in_v_units(progress: ProgressCallback, v_scale: float) -> ProgressCallback:
    """``progress`` fed with bounds and violations in V's own units (the solver works in V / v_scale)."""

    def scale(v: float | None) -> float | None:
        return None if v is None else v * v_scale

    def report(p: Progress) -> None:
        progress(dataclasses.replace(p, best_bound=scale(p.best_bound), best_violation=scale(p.best_violation)))

    return report


def _in_units(problem: Problem, condition: Condition, units: Units, result: ConditionResult,
              claim_inputs: tuple[float, float | None] | None) -> ConditionResult:
    """``result`` (in the normalised units) in ``problem``'s own units, the point re-evaluated in float64
    on ``problem`` itself, and for a verified result the claim it proves (``verifier.claims``)."""
    c, s = units.x_scale, units.v_scale
    update: dict = {"tolerance": result.tolerance * s, "scale": s}
    if result.counterexample is not None:
        x = np.asarray(result.counterexample) * c
        update["counterexample"] = [float(v) for v in x]
        update["max_violation"] = float(problem.violation(condition, x)[0])
        if result.status is Status.VIOLATED and not update["max_violation"] > 0.0:  # never, if the units are exact
            update["status"] = Status.UNKNOWN
            update["message"] = "the counterexample did not survive the re-check in the certificate's units; " + (
                result.message)
    if result.worst_point is not None:
        x = np.asarray(result.worst_point) * c
        value = float(problem.violation(condition, x)[0])
        update["max_violation"] = value
        if value > 0.0:  # never, if the units are exact: a float64-confirmed violation refutes the claim
            update.update(status=Status.VIOLATED, counterexample=[float(v) for v in x], worst_point=None,
                          message="a point re-evaluated in the certificate's units violates the claim; "
                          + result.message)
        else:
            update["worst_point"] = [float(v) for v in x]
    if result.upper_bound is not None:
        update["upper_bound"] = result.upper_bound * s
    verified = update.get("status", result.status) is Status.VERIFIED
    if verified and update.get("upper_bound") is not None and claim_inputs is not None:
        ub = update["upper_bound"]
        if condition == "positivity":
            update["proven"] = positivity_claim(problem, ub)
        else:
            update["proven"] = decrease_claim(problem, ub, *claim_inputs)
    return result.model_copy(update=update)


def verify_certificate(cert: Certificate | Problem, options: VerifyOptions | None = None) -> VerificationReport:
    """Verify the requested conditions of ``cert`` (compiled once into a ``Problem``); see
    ``verifier.options`` for the knobs.

    A separable V is proven compositionally (``verifier.compositional_verify``) unless
    ``options.search.strategy`` is ``monolithic``, which expands it into one network first;
    ``compositional`` for a network V raises ``ValueError``.  Either strategy's results then pass the one
    claim stage (``verifier.claim_stage.settle``).
    """
    options = options or VerifyOptions()
    strategy = options.search.strategy
    if isinstance(cert, Certificate) and isinstance(cert.lyapunov, SeparableLyapunov):
        if strategy != "monolithic":
            outcome = verify_compositional(cert, options, verify_condition)
            sp = outcome.problem
            return settle(sp, {"positivity": sp.eps1, "decrease": sp.eps2}, options, outcome.results,
                          outcome.region, "compositional")
        cert = expand(cert)
    elif strategy == "compositional":
        raise ValueError("--strategy compositional needs a separable V (lyapunov.kind: separable)")
    problem = cert if isinstance(cert, Problem) else Problem.from_certificate(cert)
    results, roa = _monolithic(problem, options)
    return settle(problem, {"positivity": problem.eps1, "decrease": problem.eps2}, options, results, roa)


def _monolithic(problem: Problem, options: VerifyOptions) -> tuple[dict[str, ConditionResult],
                                                                     RegionOfAttraction | None]:
    """The monolithic strategy: every condition on the whole region, then rho where both are verified."""
    units, nproblem = normalised(problem)
    conditions = options.claim.conditions
    results: dict[str, ConditionResult] = {}
    eps1_proven = None
    for c in sorted(conditions, key=CONDITIONS.index):  # positivity first: decrease's claim uses it
        if c == "decrease" and problem.level is not None:  # the sublevel claim: decrease and invariance on S
            results.update(sublevel_conditions(problem, units, options, eps1_proven))
            break
        results[c] = verify_condition(problem, c, options, units, eps1_proven)
        proven = results[c].proven
        if c == "positivity" and proven is not None:
            eps1_proven = proven.eps
    roa = None
    if all(r.status is Status.VERIFIED for r in results.values()) and set(conditions) == {"positivity", "decrease"}:
        roa = region_of_attraction(nproblem, options) if problem.level is None else sublevel_region(nproblem)
        if roa is not None:
            roa = with_start_set(roa, problem, nproblem, options)  # s* (verifier.start_set)
            roa = roa.model_copy(update={"rho": roa.rho * units.v_scale})
            dec = results["decrease"]
            if (problem.level is None and dec.proven is not None  # the box claim only
                    and dec.proven.hole_scale is not None and dec.upper_bound is not None):
                # rho bounds V on the faces far better than eps1 * r: a sharper rate (verifier.claims)
                sharper = decrease_claim(problem, dec.upper_bound, dec.proven.hole_scale, eps1_proven, roa.rho)
                if dec.proven.eps is None or (sharper.eps is not None and sharper.eps > dec.proven.eps):
                    results["decrease"] = dec.model_copy(update={"proven": sharper})
    wanted = [c for c in conditions] + [c for c in results if c not in conditions]  # the sublevel's invariance
    return {c: results[c] for c in wanted}, roa
