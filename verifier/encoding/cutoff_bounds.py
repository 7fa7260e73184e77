"""Bound tightening under the cutoff: the columns' bounds over ``{f >= cutoff}``, before a long search.

A solve with a cutoff (``verifier.solvers.highs_backend``: ``objective_bound``) only has to establish that **no
point with f > cutoff exists** (or find one).  Every point that matters therefore satisfies the row
``c @ v + offset >= cutoff - pad``, and any bound valid over the LP relaxation of the MILP with that row
is valid for every point that matters (optimisation-based bound tightening, OBBT, with the objective
cut; cf. Caprara and Locatelli 2010, and the progressive LP bounds of MIPVerify, Tjeng et al. 2019):

* a binary ``d_j`` whose LP maximum is ``< 1 - BINARY_MARGIN`` is 0 at every such point (fixed to 0), one
  whose LP minimum is ``> BINARY_MARGIN`` is 1 (fixed to 1);
* a continuous column gets its LP minimum and maximum, widened by ``bounds.LP_BOUND_PAD`` (absolute +
  relative), as the pre-activation LP bounds are;
* an LP that is infeasible proves ``max f < cutoff`` outright (no branch and bound at all).

Rounds repeat while a binary was fixed (a fixed binary tightens the relaxation for the next round), at
most ``MAX_ROUNDS``.  It is skipped where the root LP (one solve) already proves the cutoff and for
models above ``MAX_COLUMNS`` columns (2 LPs per column and round).  The tightened model has the same rows
and the same points with ``f >= cutoff - pad``; HiGHS's answer on it is read under the cutoff as before
(``HighsSolver._read`` never claims a bound below the cutoff), so what a proof states is unchanged.
``HighsSolver(cutoff_tightening=True).solve`` applies it to a search still open after
``TIGHTEN_AFTER_NODES`` nodes (on small trees its LPs cost more than they save).  Measured (BENCHMARKS.md,
issue 34): alone, platoon_n3's whole-box decrease MILP goes from 13,485 nodes to 11,748 and platoon_n5's
level-set MILP from 6,290 to 5,922; on top of the controllers' graph facets (``verifier.encoding.region_hull``) it
saves at most 5% of the nodes and costs more CPU than it saves, so it is off by default.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import scipy.sparse as sp

from verifier.encoding.bounds import LP_BOUND_PAD
from verifier.encoding.milp import Milp

BINARY_MARGIN = 1e-5
"""A binary is fixed only when its LP range stays this far from the other value (LP tolerances are 1e-7)."""
CUT_PAD = 1e-9
"""The objective row is ``f >= cutoff - CUT_PAD (1 + |cutoff|)``: points within HiGHS's ``mip_abs_gap`` of
the cutoff are kept, so the tightening never removes more than the cutoff itself prunes."""
MAX_ROUNDS = 3
MAX_COLUMNS = 400


class TighteningLp(Protocol):
    """An LP opened once and re-costed (``verifier.solvers.highs_backend.HighsLp``)."""

    def minimize(self, cost: np.ndarray) -> float | None: ...

    def infeasible(self) -> bool: ...


class TighteningSolver(Protocol):
    def solve_lp(self, milp: Milp) -> TighteningLp: ...


@dataclass(frozen=True)
class Tightened:
    """``milp`` with the tightened column bounds; ``infeasible``: no point with ``f >= cutoff - pad`` (the
    cutoff is proven); ``fixed``: binaries fixed; ``lps``: LPs solved."""

    milp: Milp
    infeasible: bool
    fixed: int
    lps: int


def with_objective_row(milp: Milp, cutoff: float) -> Milp:
    """``milp`` with the row ``c @ v + offset >= cutoff - CUT_PAD (1 + |cutoff|)``."""
    row = sp.csr_matrix(milp.c[None, :])
    lo = cutoff - CUT_PAD * (1.0 + abs(cutoff)) - milp.offset
    return dataclasses.replace(milp, A=sp.vstack([milp.A, row], format="csr"),
                               row_lower=np.append(milp.row_lower, lo), row_upper=np.append(milp.row_upper, np.inf))


def tighten_under_cutoff(milp: Milp, cutoff: float, solver: TighteningSolver) -> Tightened:
    """The column bounds of ``milp`` (a maximisation) over the LP relaxation of ``{f >= cutoff}`` (module doc)."""
    lps = fixed = 0
    if milp.num_binaries == 0 or milp.num_cols > MAX_COLUMNS:
        return Tightened(milp, False, 0, 0)
    lp = solver.solve_lp(dataclasses.replace(milp, offset=0.0))  # minimize() then returns cost @ v exactly
    root = lp.minimize(-milp.c)
    lps += 1
    if root is None or -root + milp.offset <= cutoff:  # HiGHS ends at its root anyway (or the LP is odd)
        return Tightened(milp, False, 0, lps)
    for _ in range(MAX_ROUNDS):
        lp = solver.solve_lp(dataclasses.replace(with_objective_row(milp, cutoff), offset=0.0))
        lower, upper = milp.col_lower.copy(), milp.col_upper.copy()
        fixed_now = 0
        for j in np.flatnonzero(lower < upper):
            e = np.zeros(milp.num_cols)
            e[j] = 1.0
            lo = lp.minimize(e)
            hi = None if lo is None else lp.minimize(-e)
            lps += 1 if lo is None else 2
            if lo is None or hi is None:
                if lp.infeasible():
                    return Tightened(milp, True, fixed, lps)
                continue  # not solved to optimality: this column keeps its bounds
            hi = -hi
            if milp.integrality[j]:
                if hi < 1.0 - BINARY_MARGIN:
                    upper[j] = 0.0
                    fixed_now += 1
                elif lo > BINARY_MARGIN:
                    lower[j] = 1.0
                    fixed_now += 1
            else:
                lower[j] = max(lower[j], lo - LP_BOUND_PAD * (1.0 + abs(lo)))
                upper[j] = min(upper[j], hi + LP_BOUND_PAD * (1.0 + abs(hi)))
        upper = np.maximum(upper, lower)
        milp = dataclasses.replace(milp, col_lower=lower, col_upper=upper)
        fixed += fixed_now
        if not fixed_now:
            break
    return Tightened(milp, False, fixed, lps)
