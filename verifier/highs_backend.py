"""How the solver is called and its answer read: a ``Milp`` handed to HiGHS (highspy) in one pass.

HiGHS minimises ``g = -f`` (f the violation being maximised).  ``objective_bound`` acts as a cutoff in
that minimisation space only: with ``objective_bound = -cutoff`` HiGHS prunes every node whose dual
bound proves ``f <= cutoff``, so "infeasible" means **proved max f <= cutoff** (measured here: about 5x
fewer nodes than a plain solve).  ``objective_target`` stops at the first incumbent with
``f > target``.  ``mip_rel_gap = 0``: the relative gap is meaningless when the optimum is 0.
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from dataclasses import dataclass
from enum import StrEnum

import highspy
import numpy as np

from verifier.milp import Milp

# Tolerances every answer is subject to (stated with every proof).
MIP_FEASIBILITY_TOL = 1e-9
PRIMAL_FEASIBILITY_TOL = 1e-9
DUAL_FEASIBILITY_TOL = 1e-9
MIP_ABS_GAP = 1e-9


class SolveStatus(StrEnum):
    """What HiGHS established, in max-space terms."""

    OPTIMAL = "optimal"  # incumbent is optimal (max f == incumbent within mip_abs_gap)
    CUTOFF = "cutoff"  # no point with f > cutoff exists: proved max f <= cutoff
    TARGET = "target"  # stopped at an incumbent with f > target (prove mode)
    TIME_LIMIT = "time_limit"
    INTERRUPTED = "interrupted"
    ERROR = "error"


@dataclass(frozen=True)
class SolveResult:
    """``objective``: incumbent's f (None without one); ``upper_bound``: proven bound on max f."""

    status: SolveStatus
    objective: float | None
    upper_bound: float | None
    solution: np.ndarray | None
    nodes: int
    time_s: float
    raw_status: str


@dataclass(frozen=True)
class SolveOptions:
    """``cutoff``: prune nodes proving f <= cutoff (None: plain maximisation).  ``target``: stop at the
    first incumbent with f > target.  ``time_limit_s``: None for no limit.  ``start``: values of the
    first ``len(start)`` columns (the state x) of a starting point, e.g. the attack's
    (``verifier.attack``); HiGHS completes the other columns itself (``setSolution`` with a partial
    solution) and uses the point as its first incumbent."""

    cutoff: float | None = None
    target: float | None = None
    time_limit_s: float | None = None
    threads: int = 1
    start: np.ndarray | None = None


_banner_lock = threading.Lock()
_banner_done = False


def new_highs() -> highspy.Highs:
    """A silent ``Highs``.  HiGHS prints its banner on stdout when the first instance is made; that would
    corrupt ``--json`` output, so the first construction runs with fd 1 pointed at stderr."""
    global _banner_done
    with _banner_lock:
        if _banner_done:
            h = highspy.Highs()
        else:
            sys.stdout.flush()
            saved = os.dup(1)
            try:
                os.dup2(2, 1)
                h = highspy.Highs()
            finally:
                os.dup2(saved, 1)
                os.close(saved)
            _banner_done = True
    h.setOptionValue("output_flag", False)
    return h


def run_highs(h: highspy.Highs) -> None:
    """``h.run()``, once more after resetting this thread's scheduler if HiGHS refused to start (another
    HiGHS user in this thread, e.g. CVXPY, initialised it with another thread count)."""
    if h.run() == highspy.HighsStatus.kError and h.getModelStatus() == highspy.HighsModelStatus.kNotset:
        h.resetThreadScheduler(True)
        h.run()


def _make_highs(milp: Milp, options: SolveOptions) -> highspy.Highs:
    h = new_highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("threads", int(options.threads))
    h.setOptionValue("mip_rel_gap", 0.0)
    h.setOptionValue("mip_abs_gap", MIP_ABS_GAP)
    h.setOptionValue("mip_feasibility_tolerance", MIP_FEASIBILITY_TOL)
    h.setOptionValue("primal_feasibility_tolerance", PRIMAL_FEASIBILITY_TOL)
    h.setOptionValue("dual_feasibility_tolerance", DUAL_FEASIBILITY_TOL)
    if options.time_limit_s is not None:
        h.setOptionValue("time_limit", max(float(options.time_limit_s), 1e-3))
    if options.cutoff is not None:
        h.setOptionValue("objective_bound", -float(options.cutoff))
    if options.target is not None:
        h.setOptionValue("objective_target", -float(options.target))
    A = milp.A.tocsc()
    A.sort_indices()
    status = h.passModel(
        int(milp.num_cols), int(milp.num_rows), int(A.nnz), int(highspy.MatrixFormat.kColwise),
        int(highspy.ObjSense.kMinimize), -float(milp.offset),
        -milp.c, milp.col_lower, milp.col_upper, milp.row_lower, milp.row_upper,
        A.indptr.astype(np.int32), A.indices.astype(np.int32), A.data.astype(np.float64),
        milp.integrality.astype(np.int32),
    )
    if status == highspy.HighsStatus.kError:
        raise RuntimeError("HiGHS rejected the model")
    if options.start is not None:
        full = complete_start(milp, options.start)
        if full is not None:
            h.setSolution(full.shape[0], np.arange(full.shape[0], dtype=np.int32), full)
    return h


def complete_start(milp: Milp, x: np.ndarray, time_limit_s: float = 1.0) -> np.ndarray | None:
    """Every column's value at the point whose first ``len(x)`` columns are ``x``: the MILP with those
    columns fixed, solved (milliseconds: the binaries are then determined).  HiGHS's own completion of a
    partial ``setSolution`` was measured to take seconds, beyond the time limit, and then not be used.
    None if the fixed model has no solution within ``time_limit_s``."""
    k = int(x.shape[0])
    lower, upper = milp.col_lower.copy(), milp.col_upper.copy()
    x = np.clip(np.asarray(x, dtype=np.float64), lower[:k], upper[:k])
    lower[:k] = upper[:k] = x
    fixed = Milp(milp.c, milp.offset, lower, upper, milp.integrality, milp.A, milp.row_lower, milp.row_upper)
    h = _make_highs(fixed, SolveOptions(time_limit_s=time_limit_s))
    run_highs(h)
    if h.getInfo().primal_solution_status != 2:  # kSolutionStatusFeasible
        return None
    return np.asarray(h.getSolution().col_value, dtype=np.float64)


def solve_milp(
    milp: Milp,
    options: SolveOptions,
    on_progress=None,
    stop: threading.Event | None = None,
) -> SolveResult:
    """Maximise ``milp`` with HiGHS.

    ``on_progress(best_bound, best_objective, nodes, elapsed_s)`` is called (throttled, max-space
    values, None where unknown) during the search; setting ``stop`` interrupts the solve.
    """
    h = _make_highs(milp, options)
    start = time.perf_counter()
    last = [0.0]

    def _interrupt(e) -> None:
        if stop is not None and stop.is_set():
            e.interrupt()
        if on_progress is None:
            return
        now = time.perf_counter()
        if now - last[0] < 0.5:
            return
        last[0] = now
        d = e.data_out
        bound = -d.mip_dual_bound if math.isfinite(d.mip_dual_bound) else None
        prim = -d.mip_primal_bound if math.isfinite(d.mip_primal_bound) else None
        on_progress(bound, prim, int(d.mip_node_count), now - start)

    if on_progress is not None or stop is not None:
        h.cbMipInterrupt.subscribe(_interrupt)
    run_highs(h)
    elapsed = time.perf_counter() - start
    model_status = h.getModelStatus()
    info = h.getInfo()
    nodes = int(info.mip_node_count) if info.mip_node_count >= 0 else 0
    raw = h.modelStatusToString(model_status)
    has_point = info.primal_solution_status == 2  # kSolutionStatusFeasible
    solution = np.asarray(h.getSolution().col_value, dtype=np.float64) if has_point else None
    objective = -float(info.objective_function_value) if has_point else None
    dual = float(info.mip_dual_bound)
    bound = -dual if math.isfinite(dual) else None
    S = highspy.HighsModelStatus
    if model_status == S.kOptimal:
        status = SolveStatus.OPTIMAL
        if milp.num_binaries == 0 or bound is None:  # a pure LP: HiGHS reports no MIP dual bound
            bound = objective
        elif objective is not None:
            bound = max(bound, objective)
    elif model_status in (S.kInfeasible, S.kObjectiveBound) and options.cutoff is not None and not has_point:
        status, bound = SolveStatus.CUTOFF, float(options.cutoff)
    elif model_status == S.kObjectiveTarget:
        status = SolveStatus.TARGET
    elif model_status == S.kTimeLimit:
        status = SolveStatus.TIME_LIMIT
    elif model_status == S.kInterrupt:
        status = SolveStatus.INTERRUPTED
    else:
        status = SolveStatus.ERROR
    if options.cutoff is not None and bound is not None:
        # nodes pruned by the cutoff are only known to satisfy f <= cutoff: never claim a tighter bound
        bound = max(bound, float(options.cutoff))
    return SolveResult(status, objective, bound, solution, nodes, elapsed, raw)
