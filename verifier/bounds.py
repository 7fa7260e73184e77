"""Where pre-activation bounds come from, and which method uses which (this module does not import a solver).

Three sound sources, intersected (each is an over-approximation, so their intersection is one too):

* IBP: interval bound propagation through each operator (``verifier.operators``, Gowal et al. 2018),
  the paper's choice; layer by layer from the input box (``ibp_network``).
* symbolic: ``MilpBuilder.interval``, intervals of the MILP's affine expressions over its columns
  (stable neurons are eliminated, so correlations through them and through ``A x + B u`` are kept).
* LP: ``lp_tighten``, the LP relaxation of the partial MILP minimised and maximised per unstable neuron
  (progressive: only neurons that the cheaper bounds leave unstable are solved), through any solver that
  implements the small ``LpSolver`` protocol (``verifier.highs_backend.HighsSolver`` does).

``method`` ``ibp`` uses the first, ``symbolic`` the first two, ``lp`` all three (``tighten``).
"""

from __future__ import annotations

import logging
import time
from typing import Protocol

import numpy as np

from verifier.milp import Expr, Milp, MilpBuilder
from verifier.operators import EncodingStats, LeakyReLU, interval_affine, unstable_rows
from verifier.options import BoundsMethod

log = logging.getLogger(__name__)

# LP optima are exact only up to the solver's feasibility tolerances; widen every LP bound by this much
# (absolute + relative) so the bound stays sound.
LP_BOUND_PAD = 1e-7


class LpRelaxation(Protocol):
    """An LP opened once and re-solved with new costs."""

    def minimize(self, cost: np.ndarray) -> float | None:
        """``min cost @ v`` (cost of shape ``(num_cols,)``); None when the solve did not end optimal."""
        ...


class LpSolver(Protocol):
    """What LP tightening needs from a solver."""

    def solve_lp(self, milp: Milp) -> LpRelaxation:
        """The LP relaxation of ``milp`` (integrality dropped; its objective is ignored)."""
        ...


def ibp_network(layers: list[tuple[np.ndarray, np.ndarray]], negative_slope: float, lower: np.ndarray,
                upper: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Pre-activation bounds of every layer (the last is the output's), by IBP from ``[lower, upper]``."""
    act = LeakyReLU(negative_slope)
    out = []
    for k, (W, b) in enumerate(layers):
        zl, zu = interval_affine(W, b, lower, upper)
        out.append((zl, zu))
        if k < len(layers) - 1:
            lower, upper = act.interval(zl, zu)
    return out


def lp_tighten(builder: MilpBuilder, expr: Expr, lower: np.ndarray, upper: np.ndarray, which: np.ndarray,
               solver: LpSolver, deadline: float | None = None) -> tuple[np.ndarray, np.ndarray, int]:
    """Tighten ``[lower, upper]`` of the rows ``which`` of ``expr`` with the LP relaxation of the model so far.

    Returns the new ``(lower, upper)`` and the number of LPs solved.  A row is skipped once it is stable
    (after its lower bound is found >= 0 its upper bound is not needed to decide stability, and vice
    versa), which is the progressive part.  Failed LPs leave the bound unchanged, and so does running
    past ``deadline`` (``time.perf_counter()``): the remaining rows keep their (sound) bounds.
    """
    lower, upper = lower.copy(), upper.copy()
    if which.size == 0:
        return lower, upper, 0
    lp = solver.solve_lp(builder.build(Expr.constant(np.zeros(1))))
    C = expr.padded(builder.num_cols)
    solved = 0
    for i in which:
        if deadline is not None and time.perf_counter() >= deadline:
            break
        for sign in (1.0, -1.0):  # min z, then max z (as min -z)
            if lower[i] >= 0.0 or upper[i] <= 0.0:
                break
            opt = lp.minimize(sign * C[i])
            solved += 1
            if opt is None:
                log.debug("LP bound for row %d not proven; the bound stays", i)
                continue
            val = sign * opt + expr.const[i]
            pad = LP_BOUND_PAD * (1.0 + abs(val))
            if sign > 0:
                lower[i] = max(lower[i], val - pad)
            else:
                upper[i] = min(upper[i], val + pad)
    return lower, upper, solved


def tighten(method: BoundsMethod, builder: MilpBuilder, z: Expr, ibp: tuple[np.ndarray, np.ndarray],
            solver: LpSolver, stats: EncodingStats, deadline: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Sound bounds of ``z``: its IBP bounds, intersected with the symbolic and LP bounds as ``method`` asks.

    Past ``deadline`` (a ``time.perf_counter()`` value) the LP step is skipped: the looser bounds are still
    sound, and the time limit holds."""
    lower, upper = ibp
    if method in ("symbolic", "lp"):
        slo, shi = builder.interval(z)
        lower, upper = np.maximum(lower, slo), np.minimum(upper, shi)
    if method == "lp" and (deadline is None or time.perf_counter() < deadline):
        unstable = unstable_rows(lower, upper)
        lower, upper, solved = lp_tighten(builder, z, lower, upper, unstable, solver, deadline)
        stats.lps += solved
        stats.stable_by_lp += unstable.size - unstable_rows(lower, upper).size
    return lower, np.maximum(upper, lower)
