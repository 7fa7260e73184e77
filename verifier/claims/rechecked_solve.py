"""One MILP of a claim over S solved with its points re-checked in float64 (the sublevel and robust claims).

In prove mode HiGHS stops at the first incumbent above the cutoff (``target``); where that incumbent does
not survive the caller's float64 re-check the MILP is solved once more without a target, to prove its bound
instead.  ``SolveTally`` accumulates what the solves of one condition established.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from verifier.encoding.milp import Milp
from verifier.options import VerifyOptions
from verifier.solvers.highs_backend import HighsSolver, SolveOptions, SolveResult, SolveStatus
from verifier.solvers.subproblem import PROVEN


@dataclass
class SolveTally:
    """The bound (normalised units; inf where a solve proved nothing), node and binary counts of one
    condition's MILPs, and whether every one was proven or one ran out of time."""

    bound: float = -np.inf
    proven: bool = True
    nodes: int = 0
    binaries: int = 0
    solved: int = 0
    ran_out: bool = False

    def record(self, result: SolveResult, milp: Milp) -> None:
        """Count one finished MILP (its nodes are counted by ``solve_rechecked``)."""
        self.solved += 1
        self.binaries += milp.num_binaries
        if result.status is SolveStatus.TIME_LIMIT:
            self.ran_out = True
        ok = result.status in PROVEN and result.upper_bound is not None
        self.proven = self.proven and ok
        self.bound = max(self.bound, result.upper_bound if ok and result.upper_bound is not None else np.inf)


def solve_rechecked(milp: Milp, cutoff: float, options: VerifyOptions, deadline: float | None,
                    recheck: Callable[[np.ndarray], bool], tally: SolveTally) -> SolveResult:
    """Solve ``milp`` (prove mode: cutoff and target at ``cutoff``), hand each solver point (all columns) to
    ``recheck`` (True: a float64-confirmed violation), retarget once as the module doc says, and record the
    solve in ``tally``."""
    solver = HighsSolver(options.execution.verbose)
    target: float | None = cutoff if options.claim.mode == "prove" else None
    while True:
        remaining = None if deadline is None else max(deadline - time.perf_counter(), 1e-3)
        result = solver.solve(milp, SolveOptions(cutoff=cutoff, target=target, time_limit_s=remaining,
                                                 threads=options.execution.threads))
        tally.nodes += result.nodes
        found = result.solution is not None and recheck(result.solution)
        if result.status is SolveStatus.TARGET and not found and target is not None:
            target = None  # the incumbent did not survive the re-check: prove the bound instead
            continue
        tally.record(result, milp)
        return result
