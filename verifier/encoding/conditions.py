"""How positivity and decrease are assembled into MILPs (paper eq. 7a and 7b) over a box.

Both are maximisations whose first ``n`` columns are the state x (so a solution's ``x`` is
``solution[:n]``):

* positivity: ``max eps1 * ||x||_1 - V(x)``
* decrease:   ``max V(A x + B u(x)) - (1 - eps2) V(x)``, ``u`` the clamped controller copies.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from verifier.compiled.problem import CompiledNetwork, Problem
from verifier.encoding.milp import Expr, Milp, MilpBuilder
from verifier.encoding.network import Encoder
from verifier.encoding.operators import EncodingStats, L1Norm, interval_affine
from verifier.encoding.region_hull import add_graph_facets
from verifier.encoding.univariate import Univariate, univariate_form
from verifier.encoding.univariate import encode as encode_univariate
from verifier.options import BoundsMethod, Condition
from verifier.solvers.highs_backend import HighsSolver


@dataclass(frozen=True)
class ConditionMilp:
    """A condition's MILP over the box ``[lower, upper]``; ``milp``'s columns ``[:n]`` are x."""

    condition: Condition
    milp: Milp
    n: int
    lower: np.ndarray
    upper: np.ndarray
    stats: EncodingStats


def _lyapunov(enc: Encoder, problem: Problem, x: Expr, lower: np.ndarray, upper: np.ndarray, name: str,
              objective_sign: float) -> Expr:
    V = problem.lyapunov
    out, _ = enc.network(V.layers, V.negative_slope, x, lower, upper, name, objective_sign)
    return out


HULL_MIN_BINARIES = 16
"""A full-dimensional box's decrease MILP keeps all the controllers' graph-hull rows only with at least this
many binaries (``wants_hull_rows``), else only those that the LP optimum without them violates
(``ROOT_CUT_TOL``); a face keeps them all; every box's bounds of V(f(x)) are computed with all of them.
Measured over the committed certificates with 2-input controllers (issue 34; HiGHS nodes of the whole box,
median over 3-5 seeds, no rows / all rows / the root-violated ones): platoon_n1 (6 binaries) 17 / 21 / 15,
platoon_n2 (12) 626 / 764 / 761, learned_n1 (12) 89 / 78 / 76, platoon_n3 (18) 9,121 / 3,423 / 6,128 (one
seed, measured in the first session of issue 34);
the faces (sums over the 2n faces), no rows / all rows: 17 / 2, 632 / 67, 59 / 61, 10,857 / 4,256.
Through the CLI (default seed, ``bench/bench_trees.py``): platoon_n2's decrease 997 nodes with all rows,
541 with the root-violated ones."""

ROOT_CUT_TOL = 1e-7
"""A graph-hull row is kept on a small whole box where the LP optimum without the rows violates it by more
than this (the box and V are about 1 in the solver's units)."""


def wants_hull_rows(lower: np.ndarray, upper: np.ndarray, binaries: int) -> bool:
    """The rule of ``HULL_MIN_BINARIES``: a face (some ``lower[k] == upper[k]``), or enough binaries."""
    return bool(np.any(lower == upper)) or binaries >= HULL_MIN_BINARIES


def encode_copy(
    enc: Encoder, net: CompiledNetwork, form: Univariate | None, x: Expr, lower: np.ndarray, upper: np.ndarray,
    name: str, rng: tuple[float, float] | None = None, hull_blocks: list[int] | None = None,
) -> tuple[Expr, np.ndarray, np.ndarray, tuple[float, float] | None]:
    """One controller copy ``net(x)`` with its clamp (``controller_outputs``' rules): by its exact graph where
    ``form`` is given (``rng`` restricts its scalar; the scalar's range is returned), else as a network, with the
    facets of its graph's hull under ``enc.reductions`` (their block indices into ``hull_blocks``).  Returns
    ``(u, u_lower, u_upper, scalar range or None)``."""
    if form is not None:
        r, (rlo, rhi), z = encode_univariate(enc.builder, form, x, lower, upper, enc.stats, rng)
        return r, rlo, rhi, z
    r, (rlo, rhi) = enc.network(net.layers, net.negative_slope, x, lower, upper, name)
    if net.clamp is not None:
        r, (rlo, rhi) = net.clamp.encode(enc.builder, r, rlo, rhi, enc.stats, share_phases=enc.reductions)
    if enc.reductions:
        first = enc.builder.num_blocks
        enc.stats.graph_facets += add_graph_facets(enc.builder, net, x, r, lower, upper)
        if hull_blocks is not None:
            hull_blocks.extend(range(first, enc.builder.num_blocks))
    return r, rlo, rhi, None


def controller_outputs(
    enc: Encoder, problem: Problem, x: Expr, lower: np.ndarray, upper: np.ndarray,
    zeta: np.ndarray | None = None, hull_blocks: list[int] | None = None,
) -> tuple[Expr, np.ndarray, np.ndarray]:
    """Encode every controller copy with its clamp: the stacked ``u`` and its bounds (shape (m_total,)).

    With ``enc.reductions`` (or ``zeta``), a controller that reads its input through one scalar
    (``verifier.encoding.univariate``) is encoded by its exact piecewise-linear graph; with ``enc.reductions``, any
    other copy of few inputs also gets the facets of its graph's convex hull (``verifier.encoding.region_hull``);
    ``zeta`` (shape ``(copies, 2)``,
    only for such a controller) restricts copy j's scalar to ``[zeta[j, 0], zeta[j, 1]]`` (a piece of a
    split plan).  ``hull_blocks`` (a list): receives the builder's block indices of the graph-hull rows
    (``MilpBuilder.keep_rows`` can take them out again)."""
    net = problem.controller
    outs, los, his = [], [], []
    form = univariate_form(net.layers, net.negative_slope, net.clamp) if enc.reductions or zeta is not None else None
    if zeta is not None and form is None:
        raise ValueError("zeta ranges need a controller of one scalar (verifier.encoding.univariate)")
    for j, idx in enumerate(problem.inputs):
        rng = None if zeta is None else (float(zeta[j, 0]), float(zeta[j, 1]))
        r, rlo, rhi, z = encode_copy(enc, net, form, x.rows(idx), lower[idx], upper[idx], f"controller[{j}]", rng,
                                     hull_blocks)
        if z is not None:
            enc.stats.layer_bounds.append((f"controller[{j}].zeta", np.array([z[0]]), np.array([z[1]])))
        outs.append(r)
        los.append(rlo)
        his.append(rhi)
    return Expr.concat(outs), np.concatenate(los), np.concatenate(his)


def _root_violated_only(builder: MilpBuilder, blocks: list[int], objective: Expr) -> int:
    """Keep only the graph-hull rows (``blocks``) that the LP optimum of ``objective`` without them violates by
    more than ``ROOT_CUT_TOL`` (all of them where that LP ends without a solution); returns how many are kept."""
    milp = builder.without_blocks(blocks, objective)
    h = HighsSolver().to_highs(milp, relax=True)
    HighsSolver.run(h)
    if h.getInfo().primal_solution_status != 2:  # kSolutionStatusFeasible
        return int(sum(r.size for r in builder.block_residuals(blocks, np.zeros(milp.num_cols))))
    v = np.asarray(h.getSolution().col_value, dtype=np.float64)
    masks = [r > ROOT_CUT_TOL for r in builder.block_residuals(blocks, v)]
    builder.keep_rows(blocks, masks)
    return int(sum(m.sum() for m in masks))


def build_condition(
    problem: Problem,
    condition: Condition,
    lower: np.ndarray | None = None,
    upper: np.ndarray | None = None,
    method: BoundsMethod = "lp",
    reductions: bool = True,
    deadline: float | None = None,
    zeta: np.ndarray | None = None,
) -> ConditionMilp:
    """The MILP of ``condition`` on the box ``[lower, upper]`` (default: the problem's region).

    A face or slab is a box too (``lower[k] == upper[k]`` fixes x_k).  ``reductions``: V's last hidden
    layer is encoded without binaries where the objective's sign makes that exact (positivity and the
    ``-(1 - eps2) V(x)`` term for positive output weights, ``V(f(x))`` for negative ones), parallel
    neurons share phase binaries (see ``verifier.encoding.operators``), and the decrease keeps the controllers'
    graph-hull rows where ``wants_hull_rows`` says.  ``deadline`` (``time.perf_counter()``):
    no LP bound tightening after it (the bounds stay sound, only looser).  ``zeta`` (decrease, a controller
    of one scalar): per copy, the range of its scalar on this piece (``controller_outputs``).
    """
    if lower is None or upper is None:
        lower, upper = problem.lower, problem.upper
    n = problem.state_dim
    builder = MilpBuilder()
    enc = Encoder(builder, method, reductions, deadline=deadline)
    x = builder.add_vars(lower, upper)
    Vx = _lyapunov(enc, problem, x, lower, upper, "lyapunov(x)", -1.0)
    if condition == "positivity":
        objective = L1Norm.encode(builder, x, lower, upper, enc.stats).scale(problem.eps1) + Vx.scale(-1.0)
    elif condition == "decrease":
        hull_blocks: list[int] = []
        u, ulo, uhi = controller_outputs(enc, problem, x, lower, upper, zeta, hull_blocks)
        x_next = x.affine(problem.A) + u.affine(problem.B)
        # IBP of the successor by intervals (the naive bound); intersected with the symbolic bound of
        # A x + B u when the method asks.
        AB = np.hstack([problem.A, problem.B])
        nlo, nhi = interval_affine(AB, np.zeros(n), np.concatenate([lower, ulo]), np.concatenate([upper, uhi]))
        if method != "ibp":
            slo, shi = builder.interval(x_next)
            nlo, nhi = np.maximum(nlo, slo), np.minimum(nhi, shi)
        V_next = _lyapunov(enc, problem, x_next, nlo, nhi, "lyapunov(f(x))", 1.0)
        objective = V_next + Vx.scale(-(1.0 - problem.eps2))
        if hull_blocks and not wants_hull_rows(lower, upper, builder.num_binaries):
            enc.stats.graph_facets = _root_violated_only(builder, hull_blocks, objective)
    else:
        raise ValueError(f"unknown condition {condition!r}")
    return ConditionMilp(condition, builder.build(objective), n, lower, upper, enc.stats)
