"""The level-set plan: a RELATIVE proof of the decrease on the homogeneous hole (derivation in docs/verifier.md).

The face/slab plan (``verifier.encoding.splitting``, ``verifier.claims.proven``) proves
``L = V(f(x)) - (1 - eps2) V(x) <=
ub`` in units where V's *largest* value is about 1, and turns ``ub`` into a rate through ``ub / (s m)``, m
a lower bound of V on the faces.  When V's values spread over many decades (a separable V with weights
``q^(i-1)``, an l1 V with vehicle blocks weighted ``rho^(i-1)``) the tolerance that keeps the rate within
``max_eps_loss`` is far below what HiGHS can prove, and a true certificate comes back ``unknown``.

Premises: V bias-free, positivity proven with ``eps1' > 0`` in this run, the closed loop positively
homogeneous on ``H = s * region`` (``verifier.encoding.splitting.homogeneous_scale``, s > 0).  Take a level ``rho``
(a power of two) ``<= s eps1' r`` (r the smallest non-zero |bound|), so ``rho <= min V`` on H's faces at
non-zero bounds.  Then ``{V = rho}`` lies inside H, every ``x in H \\ {0}`` is ``t y`` with ``V(y) = rho``,
``t > 0``, and ``max_{V(y) = rho, y in H} L(y) <= ub'' rho`` gives ``V(f(x)) <= (1 - eps2 + ub'') V(x)`` on H:
eps2 is lowered by the *relative* bound ``ub''``.

Conditioning: the MILP is solved in units where the level set is about 1 in every block.

1. ``verifier.strategies.level_box.outer_box``: a proven outer bounding box B of ``{x in H : V(x) <= rho}``:
   a candidate from sampled points of the level set, proven by homogeneity (the dual bound of ``min V`` on
   every face of B inside H must exceed rho; faces that fail move out), then moved in to the level set's
   proven extents and proven again.
2. ``verifier.strategies.level_units.scaled_loop``: the closed loop in the units ``x = D x'``, ``V'(x') = V(D x') /
   rho``, one power of two ``D_g`` per scale group taken from that box (every weight maps back exactly).
3. ``build_level_milp``: ``max V'(f'(x')) - (1 - eps2)`` subject to ``V'(x') = 1`` and x' in the scaled box.

Every point the solver returns is re-evaluated in float64 on the (unscaled) problem, the referee.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from verifier.claims.proven import decrease_claim, smallest_nonzero_bound
from verifier.compiled.problem import Problem
from verifier.encoding.conditions import encode_copy
from verifier.encoding.milp import Expr, Milp, MilpBuilder
from verifier.encoding.network import Encoder
from verifier.encoding.operators import interval_affine
from verifier.encoding.splitting import SplitPlan
from verifier.encoding.univariate import univariate_form
from verifier.options import VerifyOptions
from verifier.results import ConditionResult, ProvenClaim, Status
from verifier.solvers.highs_backend import MIP_ABS_GAP, MIP_FEASIBILITY_TOL, HighsSolver, SolveOptions, SolveStatus
from verifier.solvers.subproblem import PROVEN
from verifier.strategies.driver import first_conclusive
from verifier.strategies.level_box import outer_boxes
from verifier.strategies.level_units import (
    ScaledLoop,
    block_scales,
    describe_spread,
    scale_groups,
    scaled_loop,
)

log = logging.getLogger(__name__)

def power_of_two_below(value: float) -> float:
    """The largest power of two ``<= value`` (value > 0, finite)."""
    m, e = math.frexp(value)  # value = m 2^e, 0.5 <= m < 1
    return math.ldexp(1.0, e - 1)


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
        form = univariate_form(net.layers, net.negative_slope, net.clamp) if enc.reductions else None
        r, rlo, rhi, _ = encode_copy(enc, net, form, x.rows(idx), lo[idx], hi[idx], f"controller[{j}]")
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
    race: str = ""  # which box's MILP gave this outcome, where two were raced (``_race``)


def prove_level_set(problem: Problem, hole_scale: float, level: float, options: VerifyOptions, tolerance: float,
                    deadline: float | None = None) -> LevelSetOutcome:
    """The level-set plan on ``H = hole_scale * region`` at ``level`` (a power of two <= min V on H's faces);
    ``tolerance``: the relative bound that counts as proven.  Where ``outer_boxes`` gives two boxes and more
    than one worker is allowed, the MILP in each is solved at once (``_race``): the first conclusive answer
    stops the other.  Raises ``ValueError`` where the units are not exact (the caller then reports ``unknown``)."""
    H = hole_scale * problem.lower, hole_scale * problem.upper
    boxes, notes = outer_boxes(problem, H[0], H[1], level, options, deadline)
    if len(boxes) == 1 or options.execution.worker_count == 1:
        return _solve_in_box(problem, H, boxes[0], level, options, tolerance, deadline, None, notes)
    return _race(problem, H, boxes, level, options, tolerance, deadline, notes)


def _race(problem: Problem, H: tuple[np.ndarray, np.ndarray], boxes: list[tuple[np.ndarray, np.ndarray]],
          level: float, options: VerifyOptions, tolerance: float, deadline: float | None, notes: list[str]
          ) -> LevelSetOutcome:
    """``_solve_in_box`` in the tightened box and in the sampled box, one thread each; the first outcome that
    is proven or found a violation stops the other (else the tighter bound is kept).  Both are sound: the
    same claim either way, only the tree differs."""
    names = ("the level set's extents", "the sampled box")
    stops = [threading.Event() for _ in boxes]

    def solve(i: int) -> Callable[[], LevelSetOutcome]:
        return lambda: _solve_in_box(problem, H, boxes[i], level, options, tolerance, deadline, stops[i], list(notes))

    def failed(name: str, e: Exception) -> None:  # a ValueError: the units are not exact in this box (expected)
        if not isinstance(e, ValueError):
            log.warning("the level-set MILP in %s failed: %r", name, e)

    name, out, concluded = first_conclusive(
        {names[i]: (stops[i], solve(i)) for i in range(len(boxes))},
        lambda o: o.proven or (o.violation or 0.0) > 0.0,
        lambda o: np.inf if o.upper_bound is None else o.upper_bound, failed)
    how = "finished first" if concluded else "had the tighter bound"
    return dataclasses.replace(out, race=f"raced in the level set's extents and in the sampled box: {name} {how}")


def _solve_in_box(problem: Problem, H: tuple[np.ndarray, np.ndarray], box: tuple[np.ndarray, np.ndarray],
                  level: float, options: VerifyOptions, tolerance: float, deadline: float | None,
                  stop: threading.Event | None, notes: list[str]) -> LevelSetOutcome:
    """The level-set MILP in the proven outer box ``box`` (module doc, steps 2 and 3); ``stop`` interrupts it."""
    (H_lo, H_hi), (box_lo, box_hi) = H, box
    D = block_scales(scale_groups(problem), np.maximum(np.maximum(-box_lo, box_hi), np.finfo(float).tiny))
    loop = scaled_loop(problem, box_lo, box_hi, D, level)
    milp = build_level_milp(loop, options, deadline)
    prove = options.claim.mode == "prove"
    target = tolerance if prove else None
    for _ in range(2):
        left = None if deadline is None else max(deadline - time.perf_counter(), 1e-3)
        res = HighsSolver(options.execution.verbose).solve(milp, SolveOptions(
            cutoff=0.0 if prove else None, target=target, time_limit_s=left, threads=options.execution.threads),
            stop=stop)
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


class OutsideSolve(Protocol):
    """What the plan on the region outside the hole established (``verifier.strategies.driver.Driver``): per solved box
    its bound and whether it was proven; the best float64-checked point (the attack's included)."""

    bounds: list[float]
    proven: list[bool]
    best_violation: float
    best_point: np.ndarray | None
    notes: list[str]
    nodes: int
    binaries: int
    solved: int


def _fmt(value: float | None) -> str:
    return "none proven" if value is None else f"{value:.3g}"


def level_set_result(original: Problem, problem: Problem, x_scale: float, v_scale: float, plan: SplitPlan,
                     options: VerifyOptions, eps1_proven: float, rel_tol: float, outside: OutsideSolve,
                     started: float) -> tuple[ConditionResult, tuple | None]:
    """The decrease's result (in ``problem``'s units, the normalised ``original``: ``x = x_scale y``, ``V =
    v_scale V_n``) from the level-set plan on ``H = plan.scale * region`` and ``outside`` (the plan's boxes,
    solved where ``plan.scale < 1``), and the arguments of ``level_set_claim`` but its slack (None: not
    verified).  Verified needs both proven: the relative bound <= ``rel_tol`` (the user's tolerance, at most
    half of ``max_eps_loss * eps2``), the outside's bounds <= ``options.claim.tolerance``; any
    float64-confirmed violation (attack, outside, level set) makes it violated."""
    claim = options.claim
    deadline = None if options.search.time_limit_s is None else started + options.search.time_limit_s
    eps1_n = eps1_proven * x_scale / v_scale  # exact: powers of two
    level = power_of_two_below(math.nextafter(plan.scale * eps1_n * smallest_nonzero_bound(problem), 0.0))
    out, why = None, ""
    if not (claim.mode == "prove" and outside.best_violation > 0.0):
        try:
            out = prove_level_set(problem, plan.scale, level, options, rel_tol, deadline)
        except ValueError as exc:
            why = f"level-set plan not applicable: {exc}"
    has_outside = plan.scale < 1.0
    out_ub = max(outside.bounds) if has_outside and outside.bounds else (None if has_outside else -np.inf)
    out_ok = not has_outside or (all(outside.proven) and out_ub is not None and out_ub <= claim.tolerance)
    value, point = outside.best_violation, outside.best_point
    if out is not None and out.violation is not None and out.violation > value:
        value, point = out.violation, out.point
    add_ub = None  # an additive bound over the region (normalised units)
    if out is not None and out.upper_bound is not None and out_ub is not None:
        add_ub = max(out_ub, max(out.upper_bound, 0.0) * out.v_max)
    violated = value > 0.0
    done = (not violated and out is not None and out.proven and out.upper_bound is not None
            and out.upper_bound <= rel_tol and out_ok)
    status = Status.VIOLATED if violated else (Status.VERIFIED if done else Status.UNKNOWN)
    parts = [] if out is None else [
        f"level-set plan on {{V = {level * v_scale:.3g}}} inside the homogeneous hole {plan.scale:.4g} * region: "
        f"relative bound {_fmt(out.upper_bound)} <= {rel_tol:g} needed (HiGHS mip_abs_gap {MIP_ABS_GAP:g}, "
        f"feasibility tolerance {MIP_FEASIBILITY_TOL:g}, in units where the level set is about 1 in every block; "
        f"outer box: {describe_spread(out.scales)}, {out.binaries} binaries, {out.nodes} nodes"
        f"{'; ' + out.race if out.race else ''})"]
    if has_outside:
        parts.append(f"outside the hole, {plan.kind} ({plan.reason}): bound {_fmt(out_ub)} <= {claim.tolerance:g} "
                     f"x V's scale {v_scale:g} needed")
    notes = [n for n in [why, *([] if out is None else out.notes), *dict.fromkeys(outside.notes)] if n]
    head = {Status.VIOLATED: "a counterexample (not proven worst)", Status.VERIFIED: "proven"}.get(
        status, "; ".join(notes) or "not proven")
    result = ConditionResult(
        status=status, mode=claim.mode, bounds=options.encoding.bounds, solve_time_s=time.perf_counter() - started,
        tolerance=max(claim.tolerance if has_outside else 0.0, rel_tol * (out.v_max if out is not None else 0.0)),
        binaries=outside.binaries + (out.binaries if out else 0), nodes=outside.nodes + (out.nodes if out else 0),
        subproblems=outside.solved + (out is not None), upper_bound=add_ub,
        max_violation=None if point is None else float(value),
        counterexample=None if not violated or point is None else [float(v) for v in point],
        worst_point=None if violated or point is None else [float(v) for v in point],
        ran_out="time_limit" if status is Status.UNKNOWN and "time limit reached" in notes else None,
        message="; ".join([head, *parts]),
    )
    if status is not Status.VERIFIED or out is None or out.upper_bound is None:
        return result, None
    out_claim = None
    if has_outside and out_ub is not None:
        out_claim = decrease_claim(original, out_ub * v_scale, plan.scale, eps1_proven)
    return result, (original, out.upper_bound, plan.scale, level * v_scale, out_claim)
