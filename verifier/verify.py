"""The verifier's entry point: a certificate in, a typed ``VerificationReport`` out.

For each condition: plan the sub-boxes (``verifier.splitting``), build each MILP
(``verifier.conditions``), solve them with HiGHS (``verifier.highs_backend``), possibly in parallel
threads (HiGHS releases the GIL), and re-evaluate every solver point in float64
(``verifier.forward``).  The verdict rules:

* ``violated``: some point's float64 re-evaluated violation is > 0 (a refutation, whatever the solver
  status);
* ``verified``: every sub-problem ended proven (optimal, or infeasible under the cutoff) with its
  proven upper bound <= ``tolerance``; never from a time limit;
* ``unknown``: anything else, with the best bound and best point so far.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass, field

import numpy as np

from verifier.certificate import Certificate
from verifier.conditions import build_condition
from verifier.forward import VIOLATIONS
from verifier.highs_backend import (
    MIP_ABS_GAP,
    MIP_FEASIBILITY_TOL,
    SolveOptions,
    SolveStatus,
    solve_milp,
)
from verifier.results import (
    Condition,
    ConditionResult,
    Progress,
    Status,
    VerificationReport,
    VerifyOptions,
)
from verifier.roa import region_of_attraction
from verifier.splitting import plan_split

log = logging.getLogger(__name__)

PROVEN = (SolveStatus.OPTIMAL, SolveStatus.CUTOFF)


@dataclass
class _Shared:
    """State shared by the sub-problems of one condition (guarded by ``lock``)."""

    best_violation: float = -np.inf
    best_point: np.ndarray | None = None
    stop: threading.Event = field(default_factory=threading.Event)
    lock: threading.Lock = field(default_factory=threading.Lock)
    nodes: int = 0
    binaries: int = 0
    splits: int = 0
    bounds: list[float | None] = field(default_factory=list)
    proven: list[bool] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def _recheck(cert: Certificate, condition: Condition, x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[
    np.ndarray, float
]:
    """The solver's point clipped into its box and its float64 violation by a plain forward pass."""
    x = np.clip(x, lo, hi)
    return x, float(VIOLATIONS[condition](cert, x)[0])


Box = tuple[np.ndarray, np.ndarray, int]  # lower, upper, split depth


def split_box(cert: Certificate, lo: np.ndarray, hi: np.ndarray) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """Halve a box along its most influential free coordinate: width times the l1 norm of the first-layer
    weights that read it (V's and the controller's)."""
    W_v = np.abs(cert.lyapunov.layers[0].arrays()[0]).sum(axis=0)
    W_c = np.abs(cert.controller.layers[0].arrays()[0]).sum(axis=0)
    reads = W_v + (np.tile(W_c, cert.state_dim // W_c.shape[0]) if cert.system.kind == "platoon" else W_c)
    score = (hi - lo) * reads
    k = int(np.argmax(score))
    mid = 0.5 * (lo[k] + hi[k])
    left_hi, right_lo = hi.copy(), lo.copy()
    left_hi[k], right_lo[k] = mid, mid
    return (lo, left_hi), (right_lo, hi)


def _solve_box(
    cert: Certificate,
    condition: Condition,
    box: Box,
    options: VerifyOptions,
    deadline: float | None,
    shared: _Shared,
    started: float,
) -> list[Box]:
    """Solve one sub-box; returns its halves instead when its leaf budget ran out (input splitting)."""
    lo, hi, depth = box
    if shared.stop.is_set():
        with shared.lock:
            shared.bounds.append(None)
            shared.proven.append(False)
        return []
    splittable = options.split == "auto" and options.leaf_time_s is not None and depth < options.max_split_depth
    leaf_budget = options.leaf_time_s if splittable else None
    problem = build_condition(cert, condition, lo, hi, options.bounds, options.convex_relax)
    tol = options.tolerance
    with shared.lock:
        shared.binaries += problem.milp.num_binaries
        best = shared.best_violation
    cutoff = None
    if options.use_cutoff:
        # worst mode: a sub-problem only needs to beat the best violation found so far
        cutoff = tol if options.mode == "prove" else max(tol, best)
    target = tol if (options.mode == "prove" and options.use_cutoff) else None

    def on_progress(bound, prim, nodes, elapsed):
        if options.progress is not None:
            options.progress(Progress(condition, time.perf_counter() - started, bound, prim, nodes))

    for attempt in range(2):
        remaining = None if deadline is None else max(deadline - time.perf_counter(), 1e-3)
        if leaf_budget is not None and (remaining is None or remaining > 2 * leaf_budget):
            remaining = leaf_budget
        else:
            leaf_budget = None
        result = solve_milp(
            problem.milp,
            SolveOptions(cutoff=cutoff, target=target, time_limit_s=remaining, threads=options.threads),
            on_progress if options.progress is not None else None,
            shared.stop,
        )
        violation = None
        if result.solution is not None:
            x, violation = _recheck(cert, condition, result.solution[: problem.n], lo, hi)
            with shared.lock:
                if violation > shared.best_violation:
                    shared.best_violation, shared.best_point = violation, x
        if violation is not None and violation > 0.0 and options.mode == "prove":
            shared.stop.set()
        if result.status is SolveStatus.TARGET and not (violation is not None and violation > 0.0) and attempt == 0:
            target = None  # the first incumbent did not survive the re-check: search for the worst
            shared.notes.append("a target incumbent failed the float64 re-check; re-solved for the worst")
            continue
        break
    found = violation is not None and violation > 0.0
    if result.status is SolveStatus.TIME_LIMIT and leaf_budget is not None and not found:
        with shared.lock:
            shared.nodes += result.nodes
            shared.splits += 1
        return [(a, b, depth + 1) for a, b in split_box(cert, lo, hi)]
    with shared.lock:
        shared.nodes += result.nodes
        proven = result.status in PROVEN
        optimum_above_tol = (
            result.status is SolveStatus.OPTIMAL and result.objective is not None and result.objective > tol
        )
        if optimum_above_tol and (violation is None or violation <= 0.0):
            proven = False
            shared.notes.append(
                f"solver optimum {result.objective:.3g} did not survive the float64 re-check "
                f"({violation}); treated as unproven"
            )
        shared.bounds.append(result.upper_bound)
        shared.proven.append(proven)
        if result.status is SolveStatus.TIME_LIMIT:
            shared.notes.append("time limit reached")
    return []


def _run_queue(
    cert: Certificate, condition: Condition, boxes: list[Box], options: VerifyOptions, deadline: float | None,
    shared: _Shared, started: float,
) -> int:
    """Solve every box, and the halves of those that ran out of their leaf budget; returns the count."""
    solved = 0
    workers = options.workers or (os.cpu_count() or 1)
    if workers == 1:
        stack = list(reversed(boxes))
        while stack:
            solved += 1
            stack.extend(reversed(_solve_box(cert, condition, stack.pop(), options, deadline, shared, started)))
        return solved
    with ThreadPoolExecutor(max_workers=workers) as pool:
        pending = {pool.submit(_solve_box, cert, condition, b, options, deadline, shared, started) for b in boxes}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                solved += 1
                for child in fut.result():
                    pending.add(pool.submit(_solve_box, cert, condition, child, options, deadline, shared, started))
    return solved


def verify_condition(cert: Certificate, condition: Condition, options: VerifyOptions) -> ConditionResult:
    """Verify one condition on the certificate's region (see the module doc for the verdict rules)."""
    started = time.perf_counter()
    deadline = None if options.time_limit_s is None else started + options.time_limit_s
    plan = plan_split(cert, condition, options.bounds, options.split == "auto")
    shared = _Shared()
    # the largest boxes first: they hold the hardest sub-problems
    boxes = sorted(plan.boxes, key=lambda b: -float(np.prod(np.maximum(b[1] - b[0], 1e-12))))
    solved = _run_queue(cert, condition, [(lo, hi, 0) for lo, hi in boxes], options, deadline, shared, started)
    tol = options.tolerance
    elapsed = time.perf_counter() - started
    point = None if shared.best_point is None else [float(v) for v in shared.best_point]
    max_violation = None if shared.best_point is None else shared.best_violation
    bounds = shared.bounds
    upper = None if any(b is None for b in bounds) or not bounds else max(bounds)
    common = dict(
        mode=options.mode, tolerance=tol, binaries=shared.binaries, nodes=shared.nodes,
        subproblems=solved, bounds=options.bounds, solve_time_s=elapsed,
    )
    split_note = f"{plan.kind}: {plan.reason}"
    if shared.splits:
        split_note += f"; {shared.splits} sub-boxes split in halves after {options.leaf_time_s:g} s each"
    if max_violation is not None and max_violation > 0.0:
        worst = options.mode == "worst" and all(shared.proven)
        msg = "worst case (proven)" if worst else "a counterexample (not proven worst)"
        return ConditionResult(
            status=Status.VIOLATED, max_violation=max_violation, upper_bound=upper, counterexample=point,
            message=f"{msg}; {split_note}", **common,
        )
    if all(shared.proven) and upper is not None and upper <= tol:
        return ConditionResult(
            status=Status.VERIFIED, max_violation=max_violation, upper_bound=upper, counterexample=point,
            message=(
                f"proven max violation <= {tol:g} (HiGHS mip_abs_gap {MIP_ABS_GAP:g}, feasibility "
                f"tolerance {MIP_FEASIBILITY_TOL:g}); {split_note}"
            ),
            **common,
        )
    notes = "; ".join(dict.fromkeys(shared.notes)) or "not proven"
    return ConditionResult(
        status=Status.UNKNOWN, max_violation=max_violation, upper_bound=upper, counterexample=point,
        message=f"{notes}; {split_note}", **common,
    )


def verify_certificate(cert: Certificate, options: VerifyOptions | None = None) -> VerificationReport:
    """Verify the requested conditions of ``cert``; see ``VerifyOptions`` for the knobs."""
    options = options or VerifyOptions()
    results = {c: verify_condition(cert, c, options) for c in options.conditions}
    verified = all(r.status is Status.VERIFIED for r in results.values())
    roa = None
    if verified and set(options.conditions) == {"positivity", "decrease"}:
        roa = region_of_attraction(cert, options)
    return VerificationReport(verified=verified, conditions=results, region_of_attraction=roa)
