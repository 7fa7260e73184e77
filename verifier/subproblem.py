"""One sub-problem: a condition's MILP on one box, solved and re-checked; a pure function of its inputs.

``solve_box`` is what every executor runs (a thread here, a Ray worker elsewhere): it builds the MILP,
solves it with HiGHS, re-evaluates the solver's point in float64 and says what was established.  The
driver (``verifier.verify``) owns all shared state (best violation, cutoffs, verdicts).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from verifier.certificate import Certificate
from verifier.conditions import build_condition
from verifier.forward import VIOLATIONS
from verifier.highs_backend import SolveOptions, SolveStatus, solve_milp
from verifier.results import Condition, VerifyOptions

PROVEN = (SolveStatus.OPTIMAL, SolveStatus.CUTOFF)


@dataclass(frozen=True)
class BoxTask:
    """A box ``[lower, upper]`` (a face when some ``lower[k] == upper[k]``) and its split depth."""

    lower: np.ndarray
    upper: np.ndarray
    depth: int = 0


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


def split_box(cert: Certificate, lo: np.ndarray, hi: np.ndarray) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """Halve a box along its most influential free coordinate: width times the l1 norm of the first-layer
    weights that read it (V's and the controller's)."""
    W_v = np.abs(cert.lyapunov.layers[0].arrays()[0]).sum(axis=0)
    W_c = np.abs(cert.controller.layers[0].arrays()[0]).sum(axis=0)
    reads = W_v + (np.tile(W_c, cert.state_dim // W_c.shape[0]) if cert.system.kind == "platoon" else W_c)
    k = int(np.argmax((hi - lo) * reads))
    mid = 0.5 * (lo[k] + hi[k])
    left_hi, right_lo = hi.copy(), lo.copy()
    left_hi[k], right_lo[k] = mid, mid
    return (lo, left_hi), (right_lo, hi)


def solve_box(
    cert: Certificate,
    condition: Condition,
    task: BoxTask,
    options: VerifyOptions,
    cutoff: float | None,
    time_limit_s: float | None,
    stop: threading.Event | None = None,
    on_progress: Callable[[float | None, float | None, int, float], None] | None = None,
    start: np.ndarray | None = None,
) -> BoxOutcome:
    """Solve ``condition`` on ``task``'s box with HiGHS (``cutoff`` in max space, None: plain max).

    ``start``: a point x of shape ``(n,)`` (the best so far, e.g. the attack's) handed to HiGHS as its
    starting solution when it lies in the box."""
    lo, hi = task.lower, task.upper
    tol = options.tolerance
    splittable = (
        options.split != "none" and options.leaf_time_s is not None and task.depth < options.max_split_depth
    )
    leaf_budget = options.leaf_time_s if splittable else None
    problem = build_condition(cert, condition, lo, hi, options.bounds, options.reduce_binaries)
    target = tol if (options.mode == "prove" and cutoff is not None) else None
    notes: list[str] = []
    if start is not None and not (np.all(start >= lo) and np.all(start <= hi)):
        start = None
    started = time.perf_counter()
    nodes = 0
    for attempt in range(2):
        remaining = None if time_limit_s is None else max(time_limit_s - (time.perf_counter() - started), 1e-3)
        if leaf_budget is not None and (remaining is None or remaining > 2 * leaf_budget):
            remaining = leaf_budget
        else:
            leaf_budget = None
        result = solve_milp(
            problem.milp,
            SolveOptions(cutoff=cutoff, target=target, time_limit_s=remaining, threads=options.threads, start=start),
            on_progress,
            stop,
        )
        nodes += result.nodes
        point = violation = None
        if result.solution is not None:
            point = np.clip(result.solution[: problem.n], lo, hi)
            violation = float(VIOLATIONS[condition](cert, point)[0])
        found = violation is not None and violation > 0.0
        if result.status is SolveStatus.TARGET and not found and attempt == 0:
            target = None  # the first incumbent did not survive the re-check: search for the worst
            notes.append("a target incumbent failed the float64 re-check; re-solved for the worst")
            continue
        break
    binaries = problem.milp.num_binaries
    if result.status is SolveStatus.TIME_LIMIT and leaf_budget is not None and not found:
        halves = tuple(BoxTask(a, b, task.depth + 1) for a, b in split_box(cert, lo, hi))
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
