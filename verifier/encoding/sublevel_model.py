"""The MILP of a box and a network V, ``x in [lo, hi]`` with V(x) encoded (optionally ``V(x) <= at_most``), and its
coordinates' extremes over that set: one model, re-costed per coordinate.

Three users, in their own units: the sublevel and robust claims' MILPs over S
(``verifier.claims.sublevel._sublevel_x``, which go on to encode the successor), the level-set plan's outer box
(``verifier.strategies.level_box``: ``min V`` on a box face, and the level set's extents) and the guarantee in
metres (``verifier.claims.guarantee``: the ultimate set's and the minimum gap's coordinate bounds).  V's neurons
in which V is non-decreasing are relaxed (``Encoder.network``'s ``objective_sign`` -1) unless a floor row needs
the exact V: every relaxed point has a V no smaller than the true one at its x, so neither ``min V`` nor the
feasible x of ``V(x) <= at_most`` change.
"""

from __future__ import annotations

import numpy as np

from verifier.compiled.problem import CompiledNetwork
from verifier.encoding.milp import Expr, Milp, MilpBuilder
from verifier.encoding.network import Encoder
from verifier.options import EncodingOptions
from verifier.solvers.highs_backend import HighsSolver, SolveOptions, SolveResult


def sublevel_rows(V: CompiledNetwork, lo: np.ndarray, hi: np.ndarray, method: str, reductions: bool,
                  deadline: float | None = None, at_most: float | None = None, floor: float | None = None
                  ) -> tuple[MilpBuilder, Encoder, Expr, Expr]:
    """The builder with x in ``[lo, hi]`` (shapes ``(n,)``, x the first n columns), V(x) encoded and, where given,
    the row ``V(x) <= at_most``: ``(builder, enc, x, V(x))``, for callers that encode more (the sublevel claim's
    successor).  ``floor``: the row ``floor <= V(x) <= at_most`` instead, V(x) encoded exactly (a lower row needs
    the true V, not the relaxation that only bounds it below).  ``deadline`` (``time.perf_counter()``) bounds the
    LP bound tightening."""
    if floor is not None and at_most is None:
        raise ValueError("a floor on V(x) needs its upper row (at_most)")
    builder = MilpBuilder()
    enc = Encoder(builder, method, reductions, deadline=deadline)  # type: ignore[arg-type]
    x = builder.add_vars(lo, hi)
    Vx, _ = enc.network(V.layers, V.negative_slope, x, lo, hi, "lyapunov(x)", -1.0 if floor is None else None)
    if at_most is not None:
        builder.add_constraints(Vx, -np.inf if floor is None else floor, at_most)
    return builder, enc, x, Vx


def sublevel_milp(V: CompiledNetwork, lo: np.ndarray, hi: np.ndarray, encoding: EncodingOptions,
                  deadline: float | None = None, at_most: float | None = None) -> Milp:
    """``max -V(x)`` over ``sublevel_rows``'s model (a face's ``min V`` where the caller fixes one column; re-costed
    for ``coordinate_extremes``)."""
    builder, _, _, Vx = sublevel_rows(V, lo, hi, encoding.bounds, encoding.reductions, deadline, at_most)
    return builder.build(Vx.scale(-1.0))


def coordinate_extremes(milp: Milp, coords: list[tuple[int, bool]], solver: HighsSolver, options: SolveOptions
                        ) -> list[SolveResult]:
    """For each ``(j, upper_side)`` of ``coords`` the solve of ``max x_j`` (``upper_side``) or ``max -x_j`` over
    ``milp``'s feasible set (column j is x_j), one model re-costed per coordinate
    (``HighsSolver.solve_objectives``; ``options.time_limit_s`` covers all of them)."""
    objectives = []
    for j, upper_side in coords:
        c = np.zeros(milp.num_cols)
        c[j] = 1.0 if upper_side else -1.0
        objectives.append((c, 0.0))
    return solver.solve_objectives(milp, objectives, options)
