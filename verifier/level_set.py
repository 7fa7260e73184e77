"""The level-set plan: a RELATIVE proof of the decrease on the homogeneous hole (derivation in docs/verifier.md).

The face/slab plan (``verifier.splitting``, ``verifier.claims``) proves ``L = V(f(x)) - (1 - eps2) V(x) <=
ub`` in units where V's *largest* value is about 1, and turns ``ub`` into a rate through ``ub / (s m)``, m
a lower bound of V on the faces.  When V's values spread over many decades (a separable V with weights
``q^(i-1)``, an l1 V with vehicle blocks weighted ``rho^(i-1)``) the tolerance that keeps the rate within
``max_eps_loss`` is far below what HiGHS can prove, and a true certificate comes back ``unknown``.

Premises: V bias-free, positivity proven with ``eps1' > 0`` in this run, the closed loop positively
homogeneous on ``H = s * region`` (``verifier.splitting.homogeneous_scale``, s > 0).  Take a level ``rho``
(a power of two) ``<= s eps1' r`` (r the smallest non-zero |bound|), so ``rho <= min V`` on H's faces at
non-zero bounds.  Then ``{V = rho}`` lies inside H, every ``x in H \\ {0}`` is ``t y`` with ``V(y) = rho``,
``t > 0``, and ``max_{V(y) = rho, y in H} L(y) <= ub'' rho`` gives ``V(f(x)) <= (1 - eps2 + ub'') V(x)`` on H:
eps2 is lowered by the *relative* bound ``ub''``.

Conditioning: the MILP is solved in units where the level set is about 1 in every block.

1. ``outer_box``: a valid outer bounding box of ``{x in H : V(x) <= rho}``: per coordinate, the dual bound
   of ``max +-x_j`` subject to ``V(x) <= rho``, solved in units from a sampled inner estimate (then again
   in units from the box itself while they move by more than 2^4), inflated by ``BOX_SAFETY`` plus
   ``BOX_ABS`` times H's extent (HiGHS's feasibility tolerances are absolute, 1e-9 in units where the set
   is about 1) and intersected with H; checked against the sampled points of the set, which must lie in it.
2. ``scaled_loop``: per scale group (a controller copy's inputs, or a coordinate no copy reads) a power of
   two ``D_g`` from that box, ``x = D x'``: ``V'(x') = V(D x') / rho``, copy c's controller ``pi(D_c z) /
   D_c`` (``verifier.scaling._rescaled``, its clamp divided by D_c), ``A' = D^-1 A D``, ``B' = D^-1 B
   diag(D_copy)``.  Every one of these is exact in binary floating point (powers of two; checked).
3. ``build_level_milp``: ``max V'(f'(x')) - (1 - eps2)`` subject to ``V'(x') = 1`` and x' in the scaled box.

Every point the solver returns is re-evaluated in float64 on the (unscaled) problem, the referee.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from verifier.encoding import Encoder
from verifier.highs_backend import HighsSolver, SolveOptions, SolveStatus
from verifier.milp import Expr, Milp, MilpBuilder
from verifier.operators import interval_affine
from verifier.options import VerifyOptions
from verifier.problem import CompiledNetwork, Problem
from verifier.results import ProvenClaim
from verifier.scaling import _rescaled, power_of_two

log = logging.getLogger(__name__)

BOX_SAFETY = 2.0
"""The outer box's dual bounds are multiplied by this (then ``BOX_ABS`` times H's extent is added)."""
BOX_ABS = 1e-12
BOX_SAMPLES = 2048
"""Sampled points of ``{V = rho}`` (axis directions and seeded uniform directions in H)."""
MAX_REFINEMENTS = 3
"""Outer-box passes at most: each in the units of the previous pass's box."""
PROVEN = (SolveStatus.OPTIMAL, SolveStatus.CUTOFF)


def power_of_two_below(value: float) -> float:
    """The largest power of two ``<= value`` (value > 0, finite)."""
    m, e = math.frexp(value)  # value = m 2^e, 0.5 <= m < 1
    return math.ldexp(1.0, e - 1)


def scale_groups(problem: Problem) -> list[np.ndarray]:
    """State indices sharing one scale: each controller copy's inputs (when the copies read disjoint
    coordinates), and each coordinate no copy reads on its own; one group of all coordinates otherwise."""
    n = problem.state_dim
    seen = np.zeros(n, dtype=int)
    for idx in problem.inputs:
        seen[idx] += 1
    if np.any(seen > 1):
        return [np.arange(n)]
    return [np.asarray(idx) for idx in problem.inputs] + [np.array([j]) for j in np.flatnonzero(seen == 0)]


def _scales(groups: list[np.ndarray], extent: np.ndarray) -> np.ndarray:
    """Per coordinate, the power of two nearest the group's largest extent (shape ``(n,)``)."""
    D = np.ones(extent.shape[0])
    for g in groups:
        m = float(np.max(extent[g]))
        D[g] = power_of_two(m) if m > 0.0 else 1.0
    return D


def level_points(problem: Problem, lower: np.ndarray, upper: np.ndarray, level: float) -> np.ndarray:
    """Points ``y = level d / V(d)`` of ``{V = level}`` for the axis directions of ``[lower, upper]`` and
    ``BOX_SAMPLES`` seeded uniform directions in it (those inside the box): shape ``(k, n)``."""
    n = lower.shape[0]
    axis = np.vstack([np.diag(upper), np.diag(lower)])
    rng = np.random.default_rng(0)
    d = np.vstack([axis, rng.uniform(lower, upper, size=(BOX_SAMPLES, n))])
    d = d[np.abs(d).sum(axis=1) > 0.0]
    v = problem.V(d)
    d, v = d[v > 0.0], v[v > 0.0]
    y = d * (level / v)[:, None]
    return y[np.all((y >= lower) & (y <= upper), axis=1)]


@dataclass(frozen=True)
class ScaledLoop:
    """The closed loop in the units ``x = D x'``, ``V = level V'`` (all exact): ``lyapunov`` is V',
    ``controllers[c]`` copy c's ``pi(D_c z) / D_c``; ``A`` (n, n), ``B`` (n, m_total); ``lower``/``upper``
    (n,): the scaled box."""

    lyapunov: CompiledNetwork
    controllers: tuple[CompiledNetwork, ...]
    A: np.ndarray
    B: np.ndarray
    inputs: tuple[np.ndarray, ...]
    lower: np.ndarray
    upper: np.ndarray
    eps2: float
    D: np.ndarray
    level: float


def _exact_div(a: np.ndarray, b: np.ndarray, what: str) -> np.ndarray:
    out = a / b
    if not np.array_equal(out * b, a) or not np.all(np.isfinite(out)):
        raise ValueError(f"the level-set units are not exact for {what}")
    return out


def scaled_loop(problem: Problem, lower: np.ndarray, upper: np.ndarray, D: np.ndarray, level: float) -> ScaledLoop:
    """``problem`` on the box ``[lower, upper]`` in the units ``x = D x'``, ``V = level V'`` (module doc,
    step 2).  Raises ``ValueError`` where a weight would not map back exactly."""
    lo, hi = _exact_div(lower, D, "the box"), _exact_div(upper, D, "the box")
    rng = np.random.default_rng(1)
    Y = np.vstack([np.diag(hi), np.diag(lo), rng.uniform(lo, hi, size=(512, lo.shape[0]))])
    V = _rescaled(problem.lyapunov, D, level, Y)
    d_copy = [float(D[idx][0]) for idx in problem.inputs]
    if any(not np.all(D[idx] == d) for d, idx in zip(d_copy, problem.inputs, strict=True)):
        raise ValueError("a controller copy's inputs need one scale")
    ctrls = tuple(_rescaled(problem.controller, d, d, Y[:, idx])
                  for d, idx in zip(d_copy, problem.inputs, strict=True))
    m = problem.controller.layers[-1][0].shape[0]
    Du = np.repeat(np.asarray(d_copy), m)
    A = _exact_div(problem.A * D[None, :], D[:, None], "A")
    B = _exact_div(problem.B * Du[None, :], D[:, None], "B")
    if not (np.array_equal(A * D[:, None] / D[None, :], problem.A)
            and np.array_equal(B * D[:, None] / Du[None, :], problem.B)):
        raise ValueError("the level-set units are not exact for A, B")
    return ScaledLoop(V, ctrls, A, B, problem.inputs, lo, hi, problem.eps2, D, level)


def _box_milp(V: CompiledNetwork, lo: np.ndarray, hi: np.ndarray, options: VerifyOptions,
              deadline: float | None) -> Milp:
    """``V(x') <= 1`` for x' in ``[lo, hi]`` (objective 0; the caller sets it)."""
    builder = MilpBuilder()
    enc = Encoder(builder, options.encoding.bounds, options.encoding.reductions, deadline=deadline)
    x = builder.add_vars(lo, hi)
    out, _ = enc.network(V.layers, V.negative_slope, x, lo, hi, "lyapunov(x)", -1.0)
    builder.add_constraints(out, -np.inf, 1.0)
    return builder.build(Expr.constant(np.zeros(1)))


def outer_box(problem: Problem, lower: np.ndarray, upper: np.ndarray, level: float, options: VerifyOptions,
              deadline: float | None = None) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """A valid outer box of ``{x in [lower, upper] : V(x) <= level}`` (module doc, step 1; V bias-free,
    ``[lower, upper]`` around 0): ``(lo, hi, notes)``, shapes ``(n,)``, in the problem's units.

    Sound up to HiGHS's tolerances in units where the set is about 1: each bound is a dual bound of the
    maximisation (never a primal value), and where none is proven (time limit) H's own bound is kept."""
    groups = scale_groups(problem)
    pts = level_points(problem, lower, upper, level)
    inner = np.abs(pts).max(axis=0) if pts.size else np.maximum(-lower, upper)
    D = _scales(groups, np.maximum(inner, np.finfo(float).tiny))
    notes: list[str] = []
    solver = HighsSolver(options.execution.verbose)
    n = lower.shape[0]
    box_lo, box_hi = lower.copy(), upper.copy()
    for npass in range(MAX_REFINEMENTS):
        loop = scaled_loop(problem, lower, upper, D, level)
        milp = _box_milp(loop.lyapunov, loop.lower, loop.upper, options, deadline)
        extent = BOX_ABS * np.maximum(loop.upper - loop.lower, 0.0)
        b_lo, b_hi = loop.lower.copy(), loop.upper.copy()
        for j in range(n):
            for sign in (1.0, -1.0):
                if (loop.upper[j] if sign > 0 else loop.lower[j]) == 0.0:
                    continue
                c = np.zeros(milp.num_cols)
                c[j] = sign
                left = None if deadline is None else max(deadline - time.perf_counter(), 1e-3)
                res = solver.solve(dataclasses.replace(milp, c=c),
                                   SolveOptions(time_limit_s=left, threads=options.execution.threads))
                if res.upper_bound is None or res.status not in PROVEN:
                    notes.append(f"outer box: x_{j} bound not proven ({res.status.value}); H's bound kept")
                    continue
                b = BOX_SAFETY * max(res.upper_bound, 0.0) + extent[j]
                if sign > 0:
                    b_hi[j] = min(b, loop.upper[j])
                else:
                    b_lo[j] = max(-b, loop.lower[j])
        box_lo, box_hi = b_lo * D, b_hi * D  # exact: powers of two
        new_D = _scales(groups, np.maximum(np.maximum(-box_lo, box_hi), np.finfo(float).tiny))
        if np.all(np.abs(np.log2(new_D / D)) <= 4) or npass == MAX_REFINEMENTS - 1:
            break
        D = new_D
    if pts.size and not np.all((pts >= box_lo) & (pts <= box_hi)):
        raise ValueError("a sampled point of the level set lies outside the computed outer box")
    return box_lo, box_hi, notes


def build_level_milp(loop: ScaledLoop, options: VerifyOptions, deadline: float | None = None) -> Milp:
    """``max V'(A' x' + B' u'(x')) - (1 - eps2)`` subject to ``V'(x') = 1``, x' in the scaled box (module
    doc, step 3); columns ``[:n]`` are x'.  V'(x)'s last layer may be relaxed (``objective_sign`` -1): the
    relaxation only adds points of H with ``V' <= 1``, so the bound stays sound."""
    method = options.encoding.bounds
    builder = MilpBuilder()
    enc = Encoder(builder, method, options.encoding.reductions, deadline=deadline)
    lo, hi = loop.lower, loop.upper
    x = builder.add_vars(lo, hi)
    V = loop.lyapunov
    Vx, _ = enc.network(V.layers, V.negative_slope, x, lo, hi, "lyapunov(x)", -1.0)
    builder.add_constraints(Vx, 1.0, 1.0)
    outs, los, his = [], [], []
    for j, (idx, net) in enumerate(zip(loop.inputs, loop.controllers, strict=True)):
        r, (rlo, rhi) = enc.network(net.layers, net.negative_slope, x.rows(idx), lo[idx], hi[idx],
                                    f"controller[{j}]")
        if net.clamp is not None:
            r, (rlo, rhi) = net.clamp.encode(builder, r, rlo, rhi, enc.stats, share_phases=enc.reductions)
        outs.append(r)
        los.append(rlo)
        his.append(rhi)
    u = Expr.concat(outs)
    x_next = x.affine(loop.A) + u.affine(loop.B)
    AB = np.hstack([loop.A, loop.B])
    nlo, nhi = interval_affine(AB, np.zeros(lo.shape[0]), np.concatenate([lo, *los]), np.concatenate([hi, *his]))
    if method != "ibp":
        slo, shi = builder.interval(x_next)
        nlo, nhi = np.maximum(nlo, slo), np.minimum(nhi, shi)
    V_next, _ = enc.network(V.layers, V.negative_slope, x_next, nlo, nhi, "lyapunov(f(x))", 1.0)
    return builder.build(V_next + Expr.constant(np.array([-(1.0 - loop.eps2)])))


@dataclass(frozen=True)
class LevelSetOutcome:
    """What the level-set MILP established (problem units unless said).

    ``upper_bound``: the relative bound ub'' (``L <= ub'' level`` on ``{V = level}``; None: none proven);
    ``point``/``violation``: the solver's point ``D x'`` and its float64 violation on the problem (None:
    no point); ``proven``: solved to optimality or cutoff, its point (if above ``tolerance``) confirmed;
    ``v_max``: an interval bound of V on H (turns the relative bound into an additive one)."""

    upper_bound: float | None
    point: np.ndarray | None
    violation: float | None
    proven: bool
    tolerance: float
    level: float
    box: tuple[np.ndarray, np.ndarray]
    scales: np.ndarray
    v_max: float
    nodes: int
    binaries: int
    notes: tuple[str, ...]


def prove_level_set(problem: Problem, hole_scale: float, level: float, options: VerifyOptions, tolerance: float,
                    deadline: float | None = None) -> LevelSetOutcome:
    """The level-set plan on ``H = hole_scale * region`` at ``level`` (a power of two <= min V on H's faces);
    ``tolerance``: the relative bound that counts as proven.  Raises ``ValueError`` where the units are not
    exact (the caller then reports ``unknown``)."""
    H_lo, H_hi = hole_scale * problem.lower, hole_scale * problem.upper
    box_lo, box_hi, notes = outer_box(problem, H_lo, H_hi, level, options, deadline)
    D = _scales(scale_groups(problem), np.maximum(np.maximum(-box_lo, box_hi), np.finfo(float).tiny))
    loop = scaled_loop(problem, box_lo, box_hi, D, level)
    milp = build_level_milp(loop, options, deadline)
    prove = options.claim.mode == "prove"
    target = tolerance if prove else None
    for _ in range(2):
        left = None if deadline is None else max(deadline - time.perf_counter(), 1e-3)
        res = HighsSolver(options.execution.verbose).solve(milp, SolveOptions(
            cutoff=0.0 if prove else None, target=target, time_limit_s=left, threads=options.execution.threads))
        x = None if res.solution is None else np.clip(res.solution[: problem.state_dim] * D, box_lo, box_hi)
        if res.status is not SolveStatus.TARGET or (x is not None and problem.violation("decrease", x)[0] > 0.0):
            break
        target = None  # the first incumbent did not survive the float64 re-check: solve for the worst
        notes.append("a target incumbent failed the float64 re-check; re-solved for the worst")
    point = violation = None
    if res.solution is not None:
        point = np.clip(res.solution[: problem.state_dim] * D, box_lo, box_hi)
        violation = float(problem.violation("decrease", point)[0])
        if violation > 0.0:  # L is homogeneous on H: the same direction at H's boundary violates more
            t = np.min(np.where(point > 0, H_hi / np.where(point > 0, point, 1.0),
                                np.where(point < 0, H_lo / np.where(point < 0, point, 1.0), np.inf)))
            far = np.clip(point * t, H_lo, H_hi) if np.isfinite(t) else point
            far_v = float(problem.violation("decrease", far)[0])
            if far_v > violation:
                point, violation = far, far_v
    found = violation is not None and violation > 0.0
    proven = res.status in PROVEN and not (res.status is SolveStatus.OPTIMAL and res.objective is not None
                                           and res.objective > tolerance and not found)
    if res.status is SolveStatus.TIME_LIMIT:
        notes.append("time limit reached")
    v_max = float(problem.lyapunov.interval(H_lo, H_hi)[1][0])
    return LevelSetOutcome(res.upper_bound, point, violation, proven, tolerance, level, (box_lo, box_hi), D,
                           v_max, res.nodes, milp.num_binaries, tuple(notes))


def level_set_claim(problem: Problem, relative_bound: float, hole_scale: float, level: float,
                    slab_claim: ProvenClaim | None, slack: float) -> ProvenClaim:
    """The decrease claim proven by the level-set plan on ``hole_scale * region`` (relative bound ub'' at
    ``level``, V's units) and, where ``hole_scale < 1``, the slab plan's ``slab_claim`` outside it:
    ``eps2`` lowered by ``max(ub'', slab delta)`` (rounded up; eps rounded down).  ``slack``: an additive
    bound of the violation over the region (V's units).  Only the additive form where the slabs' is."""
    where = f"on {{V = {level:.3g}}} inside the homogeneous hole {hole_scale:.4g} * region"
    if slab_claim is not None and slab_claim.eps is None:
        return ProvenClaim(statement=slab_claim.statement, slack=slab_claim.slack, as_stated=False)
    delta = max(float(relative_bound), 0.0)
    parts = [f"the level-set plan's relative bound {relative_bound:.3g} {where}"]
    if slab_claim is not None:
        delta = max(delta, slab_claim.delta or 0.0)
        parts.append(f"the slabs outside it: {slab_claim.statement}")
    eps2 = problem.eps2
    if delta == 0.0:
        return ProvenClaim(statement=f"V(f(x)) <= (1 - {eps2:.6g}) V(x) on the region, as stated ({'; '.join(parts)})",
                           eps=eps2, delta=0.0, slack=max(slack, 0.0), as_stated=slack <= 0.0,
                           hole_scale=hole_scale)
    eps = math.nextafter(eps2 - delta, -math.inf)
    return ProvenClaim(
        statement=(f"V(f(x)) <= (1 - {eps:.6g}) V(x) on the region (eps2 {eps2:.6g} lowered by {delta:.3g}: "
                   + "; ".join(parts) + ")"),
        eps=eps, delta=delta, slack=max(slack, 0.0), as_stated=False, hole_scale=hole_scale,
    )
