"""How the solver is called and its answer read: ``HighsSolver``, the one seam to HiGHS (highspy).

``to_highs`` hands a ``Milp`` to HiGHS in one ``passModel`` call (``relax=True``: its LP relaxation);
``solve`` maximises it and maps HiGHS's model status through one table (``STATUS_TABLE``, then the
cutoff rule below); ``solve_lp`` opens the LP relaxation for repeated re-costed solves (the bounds'
``LpSolver`` protocol).  HiGHS prints nothing: ``output_flag`` is off, the banner that the first
instance prints is swallowed, and ``verbose=True`` sends the solver log to stderr.


HiGHS minimises ``g = -f`` (f the violation being maximised).  ``objective_bound`` acts as a cutoff in
that minimisation space only: with ``objective_bound = -cutoff`` HiGHS prunes every node whose dual
bound proves ``f <= cutoff``, so "infeasible" means **proved max f <= cutoff** (measured here: about 5x
fewer nodes than a plain solve).  ``objective_target`` stops at the first incumbent with
``f > target``.  ``mip_rel_gap = 0``: the relative gap is meaningless when the optimum is 0.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import ClassVar

import highspy
import numpy as np

from verifier.encoding.cutoff_bounds import tighten_under_cutoff
from verifier.encoding.milp import Milp
from verifier.solvers.enumeration import enumerate_assignments, enumerates

log = logging.getLogger(__name__)

# Tolerances every answer is subject to (stated with every proof).
MIP_FEASIBILITY_TOL = 1e-9
PRIMAL_FEASIBILITY_TOL = 1e-9
DUAL_FEASIBILITY_TOL = 1e-9
MIP_ABS_GAP = 1e-9
TIGHTEN_AFTER_NODES = 1000
"""A search with a cutoff not done after this many nodes restarts on the tightened model (``HighsSolver.solve``)."""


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
    (``verifier.strategies.attack``): the other columns are completed (``HighsSolver.complete``) and the point is
    HiGHS's first incumbent (``setSolution``)."""

    cutoff: float | None = None
    target: float | None = None
    time_limit_s: float | None = None
    threads: int = 1
    start: np.ndarray | None = None


S = highspy.HighsModelStatus
STATUS_TABLE: dict[highspy.HighsModelStatus, SolveStatus] = {
    S.kOptimal: SolveStatus.OPTIMAL,
    S.kInfeasible: SolveStatus.CUTOFF,  # only under a cutoff and without a point; else ERROR (see solve)
    S.kObjectiveBound: SolveStatus.CUTOFF,
    S.kObjectiveTarget: SolveStatus.TARGET,
    S.kTimeLimit: SolveStatus.TIME_LIMIT,
    S.kInterrupt: SolveStatus.INTERRUPTED,
}
"""HiGHS model status -> what it establishes in max space; any status not listed is ``ERROR``."""

ProgressHook = Callable[[float | None, float | None, int, float], None]

_banner_lock = threading.Lock()
_banner_done = False


def _new_highs() -> highspy.Highs:
    """A ``Highs``.  The first instance in a process prints HiGHS's banner straight to fd 1, before any
    option can be set; that construction runs with fds 1 and 2 pointed at /dev/null."""
    global _banner_done
    with _banner_lock:
        if _banner_done:
            return highspy.Highs()
        sys.stdout.flush()
        sys.stderr.flush()
        saved = os.dup(1), os.dup(2)
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, 1)
            os.dup2(devnull, 2)
            h = highspy.Highs()
        finally:
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in (*saved, devnull):
                os.close(fd)
        _banner_done = True
        return h


class HighsLp:
    """The LP relaxation of one model, re-costed and re-solved in place (warm starts)."""

    def __init__(self, h: highspy.Highs, num_cols: int):
        self._h, self._n = h, num_cols
        self._idx = np.arange(num_cols, dtype=np.int32)

    def minimize(self, cost: np.ndarray) -> float | None:
        """``min cost @ v`` over the relaxation; None unless HiGHS ends optimal."""
        h = self._h
        h.changeColsCost(self._n, self._idx, cost)
        HighsSolver.run(h)
        if h.getModelStatus() != S.kOptimal:
            log.debug("LP ended %s", h.modelStatusToString(h.getModelStatus()))
            return None
        return float(h.getInfo().objective_function_value)

    def infeasible(self) -> bool:
        """The last ``minimize`` ended with the LP proven infeasible."""
        return self._h.getModelStatus() == S.kInfeasible


@dataclass(frozen=True)
class HighsSolver:
    """HiGHS through highspy.  ``verbose``: the solver log on stderr (off: HiGHS prints nothing).
    ``cutoff_tightening``: a search with a cutoff still open after ``TIGHTEN_AFTER_NODES`` nodes restarts
    with the columns' bounds tightened over ``{f >= cutoff}`` (``verifier.encoding.cutoff_bounds``).  Off by default:
    measured on the committed proofs with the controllers' graph facets (BENCHMARKS.md, issue 34) it saved
    at most 5% of the nodes and cost more CPU than it saved (platoon_n3's decrease 4,556 nodes and 3.5 s
    of CPU without, 4,357 and 4.6 s with; platoon_n5's level-set MILP 1,970 and 2.6 s, 2,461 and 3.4 s)."""

    verbose: bool = False
    cutoff_tightening: bool = False
    name: ClassVar[str] = "highs"
    supports_cutoff: ClassVar[bool] = True
    supports_target: ClassVar[bool] = True

    def to_highs(self, milp: Milp, relax: bool = False, options: SolveOptions | None = None) -> highspy.Highs:
        """A ``Highs`` holding ``milp`` as ``min -c @ v - offset`` (``relax``: every column continuous,
        HiGHS's default LP tolerances, one thread).  The only ``passModel`` of the verifier."""
        options = options or SolveOptions()
        h = _new_highs()
        h.setOptionValue("output_flag", bool(self.verbose))
        if self.verbose:
            h.setOptionValue("log_to_console", False)
            h.setOptionValue("log_file", "/dev/stderr")
        h.setOptionValue("threads", 1 if relax else int(options.threads))
        if not relax:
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
        integrality = np.zeros(milp.num_cols, dtype=np.int32) if relax else milp.integrality.astype(np.int32)
        status = h.passModel(
            int(milp.num_cols), int(milp.num_rows), int(A.nnz), int(highspy.MatrixFormat.kColwise),
            int(highspy.ObjSense.kMinimize), -float(milp.offset),
            -milp.c, milp.col_lower, milp.col_upper, milp.row_lower, milp.row_upper,
            A.indptr.astype(np.int32), A.indices.astype(np.int32), A.data.astype(np.float64),
            integrality,
        )
        if status == highspy.HighsStatus.kError:
            raise RuntimeError("HiGHS rejected the model")
        return h

    @staticmethod
    def run(h: highspy.Highs) -> None:
        """``h.run()``, once more after resetting this thread's scheduler if HiGHS refused to start
        (another HiGHS user in this thread, e.g. CVXPY, initialised it with another thread count)."""
        if h.run() == highspy.HighsStatus.kError and h.getModelStatus() == S.kNotset:
            h.resetThreadScheduler(True)
            h.run()

    def solve_lp(self, milp: Milp) -> HighsLp:
        """The LP relaxation of ``milp``, ready for ``minimize(cost)`` calls."""
        return HighsLp(self.to_highs(milp, relax=True), milp.num_cols)

    def complete(self, milp: Milp, x: np.ndarray, time_limit_s: float = 1.0) -> np.ndarray | None:
        """Every column's value at the point whose first ``len(x)`` columns are ``x``: the MILP with them fixed,
        solved (ms; HiGHS's own completion of a partial ``setSolution`` took seconds, beyond the time limit, and
        went unused).  None if the fixed model has no solution within ``time_limit_s``."""
        return self.complete_many(milp, np.asarray(x, dtype=np.float64)[None, :], time_limit_s)[0]

    def complete_many(self, milp: Milp, X: np.ndarray, time_limit_s: float = 1.0) -> list[np.ndarray | None]:
        """``complete`` at each row of X (m, k), one model passed once (the k columns' bounds changed per row)."""
        k, h = int(X.shape[1]), self.to_highs(milp, options=SolveOptions(time_limit_s=time_limit_s))
        out: list[np.ndarray | None] = []
        for x in np.clip(X, milp.col_lower[:k], milp.col_upper[:k]):
            h.changeColsBounds(k, np.arange(k, dtype=np.int32), x, x)
            self.run(h)
            ok = h.getInfo().primal_solution_status == 2  # kSolutionStatusFeasible
            out.append(np.asarray(h.getSolution().col_value, dtype=np.float64) if ok else None)
        return out

    def solve(self, milp: Milp, options: SolveOptions, on_progress: ProgressHook | None = None,
              stop: threading.Event | None = None) -> SolveResult:
        """Maximise ``milp``.

        ``on_progress(best_bound, best_objective, nodes, elapsed_s)`` is called (throttled, max-space
        values, None where unknown) during the search; setting ``stop`` interrupts the solve.  With a
        cutoff and ``cutoff_tightening``, a search not done after ``TIGHTEN_AFTER_NODES`` nodes is restarted
        on the model with its columns' bounds tightened over ``{f >= cutoff}`` (``verifier.encoding.cutoff_bounds``:
        on small trees its LPs cost more than they save); where that LP is infeasible the cutoff is proven
        there (status ``CUTOFF``).  ``nodes`` counts both searches.
        """
        start = time.perf_counter()
        if options.cutoff is None or not self.cutoff_tightening or milp.num_binaries == 0:
            return self._search(milp, options, on_progress, stop, start)[0]
        first, at_limit = self._search(milp, options, on_progress, stop, start, TIGHTEN_AFTER_NODES)
        if not at_limit:
            return first
        tightened = tighten_under_cutoff(milp, float(options.cutoff), self)
        if tightened.infeasible:
            return SolveResult(SolveStatus.CUTOFF, None, float(options.cutoff), None, first.nodes,
                               time.perf_counter() - start, "infeasible (bound tightening under the cutoff)")
        if options.time_limit_s is not None:  # the limit covers both searches and the tightening
            left = options.time_limit_s - (time.perf_counter() - start)
            options = dataclasses.replace(options, time_limit_s=max(left, 1e-3))
        second, _ = self._search(tightened.milp, options, on_progress, stop, start)
        return dataclasses.replace(second, nodes=first.nodes + second.nodes)

    def solve_objectives(self, milp: Milp, objectives: list[tuple[np.ndarray, float]], options: SolveOptions
                         ) -> list[SolveResult]:
        """Maximise each ``(c, offset)`` of ``objectives`` over ``milp``'s feasible set, one model passed once and
        re-costed in place (no cutoff, target or start: each answer is ``_read`` as ``solve``'s).  For many
        small objectives over one model (``verifier.claims.robust_set_proof``'s facets); ``options.time_limit_s``
        covers all of them."""
        if options.cutoff is not None or options.target is not None or options.start is not None:
            raise ValueError("solve_objectives takes no cutoff, target or start")
        start = time.perf_counter()
        if enumerates(milp):
            return self.solve_enumerated(milp, objectives, options, start)
        h = self.to_highs(milp, options=options)
        idx = np.arange(milp.num_cols, dtype=np.int32)
        out: list[SolveResult] = []
        for c, offset in objectives:
            if options.time_limit_s is not None:
                left = options.time_limit_s - (time.perf_counter() - start)
                h.setOptionValue("time_limit", max(left, 1e-3))
            h.changeColsCost(milp.num_cols, idx, -np.asarray(c, dtype=np.float64))
            h.changeObjectiveOffset(-float(offset))
            t0 = time.perf_counter()
            self.run(h)
            out.append(self._read(h, milp, options, time.perf_counter() - t0))
        return out

    def solve_enumerated(self, milp: Milp, objectives: list[tuple[np.ndarray, float]], options: SolveOptions,
                         start: float | None = None) -> list[SolveResult]:
        """``solve_objectives`` for a model of few binaries, every assignment enumerated
        (``verifier.solvers.enumeration``).  ``start``: ``time.perf_counter()`` at which ``options.time_limit_s``
        began (default now)."""
        start = time.perf_counter() if start is None else start
        h = self.to_highs(dataclasses.replace(milp, integrality=np.zeros_like(milp.integrality)), options=options)
        found = enumerate_assignments(h, milp, objectives, self.run, options.time_limit_s, start)
        elapsed, count, out = time.perf_counter() - start, found.assignments, []
        for (value, point), why in zip(found.best, found.failed, strict=True):
            if why or point is None:
                status = SolveStatus.TIME_LIMIT if why == "time limit" else SolveStatus.ERROR
                out.append(SolveResult(status, None, None, None, count, elapsed, why or "no feasible assignment"))
            else:
                out.append(SolveResult(SolveStatus.OPTIMAL, value, value, point, count, elapsed,
                                       f"optimal ({milp.num_binaries} binaries enumerated)"))
        return out

    def _search(self, milp: Milp, options: SolveOptions, on_progress: ProgressHook | None,
                stop: threading.Event | None, start: float, node_limit: int | None = None
                ) -> tuple[SolveResult, bool]:
        """One HiGHS branch and bound on ``milp`` and whether it stopped at ``node_limit`` nodes (its result
        then proves nothing: status ``ERROR``); ``start``: the ``perf_counter`` the times count from."""
        h = self.to_highs(milp, options=options)
        if node_limit is not None:
            h.setOptionValue("mip_max_nodes", int(node_limit))
        if options.start is not None:
            full = self.complete(milp, options.start)
            if full is not None:
                h.setSolution(full.shape[0], np.arange(full.shape[0], dtype=np.int32), full)
        last = [0.0]

        def _interrupt(e) -> None:  # noqa: ANN001 (highspy callback data)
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
        self.run(h)
        elapsed = time.perf_counter() - start
        return self._read(h, milp, options, elapsed), h.getModelStatus() == S.kSolutionLimit

    @staticmethod
    def _read(h: highspy.Highs, milp: Milp, options: SolveOptions, elapsed: float) -> SolveResult:
        """The answer in max-space terms: status from ``STATUS_TABLE``; a cutoff is claimed only when
        one was set and HiGHS has no point; the bound never claims less than the cutoff."""
        model_status = h.getModelStatus()
        info = h.getInfo()
        nodes = int(info.mip_node_count) if info.mip_node_count >= 0 else 0
        has_point = info.primal_solution_status == 2  # kSolutionStatusFeasible
        solution = np.asarray(h.getSolution().col_value, dtype=np.float64) if has_point else None
        objective = -float(info.objective_function_value) if has_point else None
        dual = float(info.mip_dual_bound)
        bound = -dual if math.isfinite(dual) else None
        status = STATUS_TABLE.get(model_status, SolveStatus.ERROR)
        if status is SolveStatus.CUTOFF:
            if options.cutoff is None or has_point:
                status = SolveStatus.ERROR
            else:
                bound = float(options.cutoff)
        elif status is SolveStatus.OPTIMAL:
            if milp.num_binaries == 0 or bound is None:  # a pure LP: HiGHS reports no MIP dual bound
                bound = objective
            elif objective is not None:
                bound = max(bound, objective)
        if options.cutoff is not None and bound is not None:
            # nodes pruned by the cutoff are only known to satisfy f <= cutoff: never claim a tighter bound
            bound = max(bound, float(options.cutoff))
        return SolveResult(status, objective, bound, solution, nodes, elapsed, h.modelStatusToString(model_status))

