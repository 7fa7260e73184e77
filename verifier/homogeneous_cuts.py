"""Rows from the closed loop's positive homogeneity: each neuron of ``V(f(x))`` at most ``c_j V(x)``.

Where V has no biases and every controller copy is positively homogeneous on the whole region
(``verifier.splitting.controller_homogeneous_on`` at scale 1, and ``u(0) = 0``), every first-layer neuron of
``V(f(x))``, ``y_j(x) = sigma(W_j (A x + B u(x)))``, is positively homogeneous on the region:
``y_j(l x) = l y_j(x)`` whenever ``x`` and ``l x`` lie in it; so is V, which is positive off the origin on
the region where positivity holds.  Take a level ``m`` at most V's minimum on the region's boundary: the
sublevel set ``S = {V <= m}`` lies inside the region, and every ray from the origin meets ``{V = m}`` in
it.  For ``x != 0`` in the region put ``x' = (m / V(x)) x`` (in ``S``); then

    y_j(x) = (V(x) / m) y_j(x') <= (V(x) / m) sigma(z_j^max),    z_j^max >= max_S W_j (A x + B u(x)),

i.e. ``y_j(x) <= c_j V(x)`` with ``c_j = sigma(z_j^max) / m``, and both sides vanish at the origin.

Why it pays: the big-M (chord) relaxation of an unstable neuron over a box holding the origin has an
offset at ``z = 0`` (``-u l / (u - l)``), so the decrease MILP's LP relaxation is positive at and near the
origin, where the violation is 0, and branch and bound must fix nearly every phase before a node's bound
drops below the cutoff.  The rows take that offset away.

Sound by construction: ``m`` is half an LP lower bound of V on each face of the region (``V``'s
relaxation contains its graph, so an LP minimum is at most the true one); ``z_j^max`` is an LP upper bound
over the decrease MILP's relaxation on the bounding box of ``S`` with the row ``V(x) <= m`` (a relaxation
holding every true point of ``S``), raised by ``PAD`` relative to the largest ``|c|``.  The rows never cut
a true point ``(x, exact neurons)`` of the region: there ``V(x)``'s expression is ``V(x)`` (or, relaxed,
no smaller).  The numbers depend on the problem only and are computed once per problem (``ratio_bounds``).
"""

from __future__ import annotations

import hashlib
import logging
import threading
from dataclasses import dataclass

import numpy as np

from verifier.encoding import Encoder
from verifier.highs_backend import HighsSolver
from verifier.milp import Expr, MilpBuilder, pad_columns
from verifier.operators import LeakyReLU
from verifier.options import BoundsMethod
from verifier.problem import Problem
from verifier.splitting import contains_origin, controller_homogeneous_on

log = logging.getLogger(__name__)

PAD = 1e-6
"""Each ``c_j`` is raised by this times ``max_j |c_j|`` (the LP solutions' tolerances, 1e-9 and below)."""
MILP_TIME_S = 5.0
LEVEL_FACTOR = 0.5
"""``m`` is this fraction of the smallest LP lower bound of V on the region's faces (any ``m`` at most the
true minimum gives the same ``c_j`` up to the LPs' looseness; the margin keeps ``S`` inside the region
whatever the LP's tolerance)."""


@dataclass(frozen=True)
class RatioBounds:
    """``level``: ``m`` (V's units of the problem); ``upper``: ``c_j`` per first-layer neuron of V, shape
    ``(h,)``, with ``sigma(W_j f(x)) <= c_j V(x)`` on the whole region."""

    level: float
    upper: np.ndarray


_cache: dict[bytes, RatioBounds | None] = {}
_lock = threading.Lock()


def _key(problem: Problem, method: BoundsMethod) -> bytes:
    """A digest of everything the bounds depend on (networks, dynamics, region, bounds method)."""
    h = hashlib.sha256(method.encode())
    arrays = [problem.A, problem.B, problem.lower, problem.upper, *problem.inputs]
    for net in (problem.lyapunov, problem.controller):
        arrays += [a for W, b in net.layers for a in (W, b)]
        h.update(repr(net.negative_slope).encode())
        if net.clamp is not None:
            arrays += [net.clamp.lower, net.clamp.upper]
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    return h.digest()


def ratio_bounds(problem: Problem, method: BoundsMethod) -> RatioBounds | None:
    """The rows' coefficients for ``problem`` (cached per problem), or None where the premises fail or an LP
    does not end optimal (then no rows: the MILP is as before)."""
    key = _key(problem, method)
    with _lock:
        if key in _cache:
            return _cache[key]
        bounds = _compute(problem, method)
        _cache[key] = bounds
        return bounds


def _lp_min(builder: MilpBuilder, expr: Expr, costs: list[np.ndarray]) -> list[float] | None:
    """``min cost @ v`` over the LP relaxation of the builder's rows, per cost (None if one fails)."""
    milp = builder.build(expr)
    lp = HighsSolver().solve_lp(milp)
    out = []
    for cost in costs:
        value = lp.minimize(pad_columns(cost[None, :], milp.num_cols)[0])
        if value is None:
            return None
        out.append(value)
    return out


def _milp_max(builder: MilpBuilder, z: Expr) -> np.ndarray | None:
    """Per row of ``z``, a proven upper bound of its maximum over the builder's MILP (None if one fails)."""
    from verifier.highs_backend import SolveOptions, SolveStatus

    out = np.empty(z.size)
    for j in range(z.size):
        result = HighsSolver().solve(builder.build(z.rows([j])), SolveOptions(time_limit_s=MILP_TIME_S))
        if result.status is not SolveStatus.OPTIMAL or result.upper_bound is None:
            return None
        out[j] = result.upper_bound
    return out


def _lyapunov(problem: Problem, builder: MilpBuilder, x: Expr, lower: np.ndarray, upper: np.ndarray,
              method: BoundsMethod) -> Expr:
    """V(x) encoded for a minimised V (its convex neurons relaxed: the relaxation holds V's graph)."""
    V = problem.lyapunov
    enc = Encoder(builder, method)
    out, _ = enc.network(V.layers, V.negative_slope, x, lower, upper, "lyapunov(x)", -1.0)
    return out


def boundary_level(problem: Problem, method: BoundsMethod) -> float | None:
    """``LEVEL_FACTOR`` times an LP lower bound of V on the region's boundary (one LP per face); None if
    not positive."""
    lower, upper = problem.lower, problem.upper
    levels = []
    for k in range(problem.state_dim):
        for side in (lower[k], upper[k]):
            lo, hi = lower.copy(), upper.copy()
            lo[k] = hi[k] = side
            builder = MilpBuilder()
            x = builder.add_vars(lo, hi)
            V = _lyapunov(problem, builder, x, lo, hi, method)
            got = _lp_min(builder, V, [V.coef[0]])
            if got is None:
                return None
            levels.append(got[0] + float(V.const[0]))
    level = LEVEL_FACTOR * min(levels)
    return level if level > 0.0 else None


def sublevel_box(problem: Problem, level: float, method: BoundsMethod) -> tuple[np.ndarray, np.ndarray] | None:
    """A box holding ``{x in region : V(x) <= level}`` (LP bounds of each coordinate), inside the region."""
    n = problem.state_dim
    builder = MilpBuilder()
    x = builder.add_vars(problem.lower, problem.upper)
    V = _lyapunov(problem, builder, x, problem.lower, problem.upper, method)
    builder.add_constraints(V, -np.inf, level)
    eye = np.eye(n)
    got = _lp_min(builder, V, [*eye, *(-eye)])
    if got is None:
        return None
    lo = np.maximum(np.array(got[:n]), problem.lower)
    hi = np.minimum(-np.array(got[n:]), problem.upper)
    return lo, np.maximum(hi, lo)


def _compute(problem: Problem, method: BoundsMethod) -> RatioBounds | None:
    from verifier.conditions import assemble_decrease  # here: conditions applies these rows

    lower, upper = problem.lower, problem.upper
    if problem.lyapunov.has_bias or not contains_origin(lower, upper) or problem.state_dim == 0:
        return None
    origin = np.zeros(problem.controller.in_features)
    if problem.controller.raw(origin).any() or problem.controller(origin).any():
        return None
    if not controller_homogeneous_on(problem, 1.0, method):
        return None
    level = boundary_level(problem, method)
    if level is None:
        return None
    box = sublevel_box(problem, level, method)
    if box is None:
        return None
    parts = assemble_decrease(problem, box[0], box[1], method, homogeneous_rows=False)
    parts.builder.add_constraints(parts.v_x, -np.inf, level)
    z = parts.v_next_layers[0][0]  # W_0 f(x), shape (h,)
    got = _lp_min(parts.builder, parts.v_x, [-row for row in z.coef])
    if got is None:
        log.debug("homogeneous rows: an LP did not end optimal; none added")
        return None
    z_max = -np.array(got) + z.const
    act = LeakyReLU(problem.lyapunov.negative_slope)
    c = act.forward(z_max) / level
    c = c + PAD * max(float(np.abs(c).max()), 1.0 / level * 1e-9)
    return RatioBounds(level, c)


def add_homogeneous_rows(builder: MilpBuilder, y: Expr, v_x: Expr, bounds: RatioBounds) -> int:
    """The rows ``y_j - c_j V(x) <= 0`` (``y``: V(f(x))'s first-layer activations, ``v_x``: V(x)'s
    expression); returns how many."""
    builder.add_constraints(y + Expr.concat([v_x] * y.size).scale(-bounds.upper), -np.inf, 0.0)
    return y.size
