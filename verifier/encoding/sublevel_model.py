"""The MILP of a box and a network V, ``x in [lo, hi]`` with V(x) encoded (optionally ``V(x) <= at_most``), and its
coordinates' extremes over that set: one model, re-costed per coordinate.

Two users, in their own units: the level-set plan's outer box (``verifier.strategies.level_box``: ``min V`` on a
box face, and the level set's extents) and the guarantee in metres (``verifier.claims.guarantee``: the ultimate
set's and the minimum gap's coordinate bounds).  V's neurons in which V is non-decreasing are relaxed
(``Encoder.network``'s ``objective_sign`` -1): every relaxed point has a V no smaller than the true one at its x,
so neither ``min V`` nor the feasible x of ``V(x) <= at_most`` change.
"""

from __future__ import annotations

import numpy as np

from verifier.compiled.problem import CompiledNetwork
from verifier.encoding.milp import Milp, MilpBuilder
from verifier.encoding.network import Encoder
from verifier.options import EncodingOptions
from verifier.solvers.highs_backend import HighsSolver, SolveOptions, SolveResult


def sublevel_milp(V: CompiledNetwork, lo: np.ndarray, hi: np.ndarray, encoding: EncodingOptions,
                  deadline: float | None = None, at_most: float | None = None) -> Milp:
    """``max -V(x)`` for x in ``[lo, hi]`` (shapes ``(n,)``; x is the model's first n columns), with the row
    ``V(x) <= at_most`` where given; ``deadline`` (``time.perf_counter()``) bounds the LP bound tightening."""
    builder = MilpBuilder()
    enc = Encoder(builder, encoding.bounds, encoding.reductions, deadline=deadline)  # type: ignore[arg-type]
    x = builder.add_vars(lo, hi)
    out, _ = enc.network(V.layers, V.negative_slope, x, lo, hi, "lyapunov(x)", -1.0)
    if at_most is not None:
        builder.add_constraints(out, -np.inf, at_most)
    return builder.build(out.scale(-1.0))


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
