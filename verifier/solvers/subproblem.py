"""One sub-problem: a condition's MILP on one box, solved and re-checked; a pure function of its inputs.

``solve_box`` is what every executor runs (a thread here, a Ray worker elsewhere): it builds the MILP,
solves it with HiGHS, re-evaluates the solver's point in float64 and says what was established.  The
driver (``verifier.strategies.driver``) owns all shared state (best violation, cutoffs, verdicts).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

from verifier.compiled.problem import Problem
from verifier.encoding.conditions import build_condition
from verifier.encoding.splitting import SplitPlan, split_box
from verifier.options import Condition, VerifyOptions
from verifier.solvers.highs_backend import HighsSolver, ProgressHook, SolveOptions, SolveStatus

PROVEN = (SolveStatus.OPTIMAL, SolveStatus.CUTOFF)


@dataclass(frozen=True)
class BoxTask:
    """A box ``[lower, upper]`` (a face when some ``lower[k] == upper[k]``) and its split depth; ``zeta``:
    the controller copies' scalar ranges on this piece (``verifier.encoding.splitting.clamp_plan``), None: the box."""

    lower: np.ndarray
    upper: np.ndarray
    depth: int = 0
    zeta: np.ndarray | None = None


def plan_tasks(plan: SplitPlan) -> list[BoxTask]:
    """The plan's pieces as tasks, the largest boxes first (they hold the hardest sub-problems)."""
    zetas = plan.zeta if plan.zeta is not None else [None] * len(plan.boxes)
    pieces = sorted(zip(plan.boxes, zetas, strict=True),
                    key=lambda p: -float(np.prod(np.maximum(p[0][1] - p[0][0], 1e-12))))
    return [BoxTask(lo, hi, zeta=z) for (lo, hi), z in pieces]


@dataclass(frozen=True)
class BoxOutcome:
    """What one sub-problem established.

    ``point``/``violation``: the solver's point clipped into the box and its float64 violation (None if
    the solver had no point); ``upper_bound``: proven bound on the max violation over the box (None if
    nothing was proven); ``proven``: the solve ended optimal or infeasible under the cutoff and its point,
    if above the tolerance, survived the re-check; ``children``: the halves to solve instead (input
    splitting), in which case nothing else counts.
    """

    point: np.ndarray | None
    violation: float | None
    upper_bound: float | None
    proven: bool
    nodes: int
    binaries: int
    children: tuple[BoxTask, ...] = ()
    notes: tuple[str, ...] = ()


def solve_box(
    problem: Problem,
    condition: Condition,
    task: BoxTask,
    options: VerifyOptions,
    cutoff: float | None,
    time_limit_s: float | None,
    stop: threading.Event | None = None,
    on_progress: ProgressHook | None = None,
    start: np.ndarray | None = None,
) -> BoxOutcome:
    """Solve ``condition`` on ``task``'s box with HiGHS (``cutoff`` in max space, None: plain max).

    ``start``: a point x of shape ``(n,)`` (the best so far, e.g. the attack's) handed to HiGHS as its
    starting solution when it lies in the box."""
    lo, hi = task.lower, task.upper
    claim, search, execution = options.claim, options.search, options.execution
    tol = claim.tolerance
    splittable = (
        search.split != "none" and search.split_after_s is not None and task.depth < search.max_split_depth
    )
    leaf_budget = search.split_after_s if splittable else None
    started = time.perf_counter()  # the time limit covers building the MILP (LP bounds) too
    deadline = None if time_limit_s is None else started + time_limit_s
    built = build_condition(problem, condition, lo, hi, options.encoding.bounds, options.encoding.reductions,
                            deadline, task.zeta)
    solver = HighsSolver(verbose=execution.verbose)
    target = tol if (claim.mode == "prove" and cutoff is not None) else None
    notes: list[str] = []
    if start is not None and not (np.all(start >= lo) and np.all(start <= hi)):
        start = None
    nodes = 0
    for attempt in range(2):
        remaining = None if time_limit_s is None else max(time_limit_s - (time.perf_counter() - started), 1e-3)
        if leaf_budget is not None and (remaining is None or remaining > 2 * leaf_budget):
            remaining = leaf_budget
        else:
            leaf_budget = None
        result = solver.solve(
            built.milp,
            SolveOptions(cutoff=cutoff, target=target, time_limit_s=remaining, threads=execution.threads,
                         start=start),
            on_progress,
            stop,
        )
        nodes += result.nodes
        point = violation = None
        if result.solution is not None:
            point = np.clip(result.solution[: built.n], lo, hi)
            violation = float(problem.violation(condition, point)[0])
        found = violation is not None and violation > 0.0
        if result.status is SolveStatus.TARGET and not found and attempt == 0:
            target = None  # the first incumbent did not survive the re-check: search for the worst
            notes.append("a target incumbent failed the float64 re-check; re-solved for the worst")
            continue
        break
    binaries = built.milp.num_binaries
    if result.status is SolveStatus.TIME_LIMIT and leaf_budget is not None and not found:
        halves = tuple(BoxTask(a, b, task.depth + 1, task.zeta) for a, b in split_box(problem, lo, hi))
        return BoxOutcome(point, violation, None, False, nodes, binaries, halves, tuple(notes))
    proven = result.status in PROVEN
    above_tol = result.status is SolveStatus.OPTIMAL and result.objective is not None and result.objective > tol
    if above_tol and not found:
        proven = False
        notes.append(
            f"solver optimum {result.objective:.3g} did not survive the float64 re-check ({violation}); "
            "treated as unproven"
        )
    if result.status is SolveStatus.TIME_LIMIT:
        notes.append("time limit reached")
    return BoxOutcome(point, violation, result.upper_bound, proven, nodes, binaries, (), tuple(notes))
