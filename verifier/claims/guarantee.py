"""The guarantee in words and in metres, with what the proof assumes (issue 30): every report carries it.

A verified certificate with a region of attraction says: a trajectory that starts in the certified set
``S`` (for a user: in the start box ``s* * box``) stays in S, hence in the box.  What that means for the
vehicles depends on what the proof assumed, which ``guarantee`` spells out: the leader's acceleration bound
(0: the leader at constant speed, the only case the nominal claims cover), no sensing noise, the nominal
model, and the headway d: only with a headway does "in the box" become a gap in metres.

**The minimum gap.**  With a headway declared and a region reported, the smallest spacing error over
``S = {x in box : V(x) <= rho}`` is bounded below by MILP, one per vehicle (``max -x_i1`` s.t. x in the box,
``V(x) <= rho``; at most ``MAX_GAP_MILPS``, the box's bound for the rest), solved in the normalised units
(``verifier.compiled.scaling``), HiGHS's dual bound widened by the claim's tolerance and rounded down:
``min_gap_m = d + min_i min_S x_i1`` [m] is a proven lower bound on every gap at every sample time of every
trajectory from S.  Where the MILP is not run (compositional proofs, no level) the box's own spacing bound
``d + min_i lower_i1`` is used: trajectories from S stay in the box.

**The ultimate bound** (issue 30): where every trajectory ends up while the leader drives, in metres and seconds.

A certificate whose sublevel claim declares ``ultimate: {level, rate: r}`` has, once ``robust_invariance``,
``robust_level`` and ``robust_decrease`` are verified (``verifier.claims.robust``), for every x in
``S = {x in region : V(x) <= rho}`` and every admissible d: ``f(x, d)`` in S, and ``V(f(x, d)) <= (1 - r) V(x)``
where ``V(x) >= level``.  Let

    rho_u = max(level, sup {V(f(x, d)) : x in the region, V(x) <= level, d admissible})    (capped at rho)

(bounded above by one MILP, ``verifier.claims.robust.build_robust_level`` with ``level`` as the level: HiGHS's
dual bound widened by the claim's tolerance).  Then ``U = {x in region : V(x) <= rho_u}`` is robustly
invariant (a point of U above ``level`` decreases, one at most ``level`` maps to V <= rho_u, and f stays in the
region because U lies in S), and along every trajectory from S, by induction, ``V_k <= max((1 - r)^k rho,
rho_u)``: every trajectory is in U after at most ``k* = ceil(ln(rho_u / rho) / ln(1 - r))`` steps, ``k* dt``
seconds, and stays there whatever the leader does within its bound.

**In the user's units** U's spacing and speed errors are bounded per vehicle by MILP (``coordinate_bounds``, as
the minimum gap: ``max +-x_j`` s.t. x in the region, ``V(x) <= rho_u``, the dual bound widened by the
tolerance; at most ``MAX_GAP_MILPS`` vehicles, the region's bounds for the rest), so the report says: after at
most ``k* dt`` s every spacing error stays within ``[spacing_min_m, spacing_max_m]``.  Everything is solved in
the normalised units (``verifier.compiled.scaling``) and returned in the certificate's.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from verifier.claims.disturbance_gain import leader_ceiling
from verifier.claims.robust import ROBUST_CONDITIONS, build_robust_level
from verifier.compiled.disturbance import Disturbance, Safety
from verifier.compiled.problem import CompiledNetwork, Problem
from verifier.compiled.scaling import normalised
from verifier.encoding.milp import Milp
from verifier.encoding.sublevel_model import coordinate_extremes, sublevel_milp
from verifier.options import VerifyOptions
from verifier.results import Guarantee, RobustSetGuarantee, StartBox, Status, UltimateGuarantee, VerificationReport
from verifier.solvers.highs_backend import HighsSolver, SolveOptions, SolveStatus

MAX_GAP_MILPS = 20
"""Vehicles whose smallest spacing error (and whose errors on U) are bounded by MILP (the first ones; the box's
bounds for the rest)."""
MILP_TIME_LIMIT_S = 60.0
"""Seconds per MILP of this module."""


def _max_bound(milp: Milp, options: VerifyOptions) -> float | None:
    """HiGHS's proven upper bound on ``milp``'s max (no cutoff), or None where it is not proven in time."""
    result = HighsSolver(options.execution.verbose).solve(
        milp, SolveOptions(time_limit_s=MILP_TIME_LIMIT_S, threads=options.execution.threads))
    if result.status is not SolveStatus.OPTIMAL or result.upper_bound is None:
        return None
    return float(result.upper_bound)


def coordinate_bounds(normal: Problem, level: float, coords: list[tuple[int, bool]], options: VerifyOptions
                      ) -> list[float]:
    """Proven bounds on ``x_j`` over ``{x in region : V(x) <= level}`` (``normal`` in normalised units, ``level``
    in its V's units), one per ``(j, upper_side)`` of ``coords``: the largest (``upper_side``) or the smallest
    value, HiGHS's dual bound widened by the claim's tolerance, never beyond the region's own bound (returned
    where a bound is not proven).  One model, re-costed per coordinate (``HighsSolver.solve_objectives``); V's
    neurons that only raise V are relaxed, which keeps the feasible x exactly the level set."""
    milp = sublevel_milp(normal.lyapunov, normal.lower, normal.upper, options.encoding, at_most=level)
    results = coordinate_extremes(milp, coords, HighsSolver(options.execution.verbose),
                                  SolveOptions(time_limit_s=MILP_TIME_LIMIT_S * len(coords),
                                               threads=options.execution.threads))
    out = []
    for (j, upper_side), r in zip(coords, results, strict=True):
        edge = float(normal.upper[j] if upper_side else normal.lower[j])
        if r.status is not SolveStatus.OPTIMAL or r.upper_bound is None:
            out.append(edge)
            continue
        bound = float(r.upper_bound) + options.claim.tolerance
        out.append(min(bound, edge) if upper_side else max(-bound, edge))
    return out


def _rho_u(normal: Problem, options: VerifyOptions) -> float | None:
    """``rho_u`` of the module doc (normalised V units), or None where its MILP is not proven."""
    assert normal.ultimate is not None and normal.level is not None
    inner = dataclasses.replace(normal, level=normal.ultimate[0])
    bound = _max_bound(build_robust_level(inner, options.encoding.bounds, options.encoding.reductions).milp, options)
    if bound is None:
        return None
    return min(normal.level, normal.ultimate[0] + max(0.0, bound + options.claim.tolerance))


def ultimate_bound(problem: Problem, report: VerificationReport, dt: float, options: VerifyOptions
                   ) -> UltimateGuarantee | None:
    """The ultimate set U of the module doc in the user's units, for a verified report whose problem declares an
    ultimate bound; None otherwise.  ``proven`` is False (and the errors are the region's) where rho_u's MILP
    is not proven."""
    if problem.ultimate is None or problem.level is None or not report.verified:
        return None
    if not all(c in report.conditions and report.conditions[c].status is Status.VERIFIED for c in ROBUST_CONDITIONS):
        return None
    units, normal = normalised(problem)
    level, rate = problem.ultimate
    rho_n = _rho_u(normal, options)
    vehicles = problem.state_dim // 2
    c = units.x_scale
    if rho_n is None:
        lo, hi = problem.lower, problem.upper
        rho_u, steps = problem.level, None
    else:
        rho_u = min(problem.level, rho_n * units.v_scale)
        steps = max(0, math.ceil(math.log(rho_u / problem.level) / math.log(1.0 - rate)))
        lo, hi = problem.lower.copy(), problem.upper.copy()
        coords = [(j, side) for j in range(2 * min(vehicles, MAX_GAP_MILPS)) for side in (False, True)]
        for (j, side), b in zip(coords, coordinate_bounds(normal, rho_n, coords, options), strict=True):
            if side:
                hi[j] = math.nextafter(b * c, math.inf)
            else:
                lo[j] = math.nextafter(b * c, -math.inf)
    return UltimateGuarantee(
        level=level, rate=rate, rho_u=rho_u, steps=steps, time_s=None if steps is None else steps * dt,
        proven=rho_n is not None,
        spacing_min_m=[float(v) for v in lo[0::2]], spacing_max_m=[float(v) for v in hi[0::2]],
        speed_error_min_mps=[float(v) for v in lo[1::2]], speed_error_max_mps=[float(v) for v in hi[1::2]])


def ultimate_words(u: UltimateGuarantee) -> str:
    """The ultimate bound in one sentence, in metres and seconds."""
    if not u.proven or u.time_s is None:
        return (f"the decrease at rate {u.rate:g} above V = {u.level:g} is proven, but the ultimate set's level was "
                "not bounded in time: no ultimate bound in metres")
    worst = max(max(-v for v in u.spacing_min_m), max(u.spacing_max_m))
    lo, hi = min(u.spacing_min_m), max(u.spacing_max_m)
    return (f"ultimately: every trajectory from the certified set is, after at most {u.time_s:.4g} s ({u.steps} "
            f"steps), in U = {{V <= {u.rho_u:.4g}}} and stays there: every spacing error within [{lo:.4g}, "
            f"{hi:.4g}] m (|e_p| <= {worst:.4g} m), whatever the disturbance does within its bounds above")


def min_spacing_error(problem: Problem, rho: float, options: VerifyOptions) -> float:
    """A proven lower bound [m] on ``min_i min x_i1`` over ``{x in box : V(x) <= rho}`` (``rho`` in V's units,
    ``problem`` a platoon with ``safety``): per vehicle the MILP of the module doc, else its box bound."""
    assert problem.safety is not None
    idx = problem.safety.spacing
    bound = float(np.min(problem.lower[idx]))
    units, normal = normalised(problem)
    c, level = units.x_scale, rho / units.v_scale
    coords = [(int(j), False) for j in idx[:MAX_GAP_MILPS]]
    best = min(coordinate_bounds(normal, level, coords, options)) if coords else np.inf
    if len(idx) > MAX_GAP_MILPS:
        best = min(best, float(np.min(normal.lower[idx[MAX_GAP_MILPS:]])))
    return max(math.nextafter(best * c, -math.inf), bound)


def _leader_words(dist: Disturbance | None, robust: RobustSetGuarantee | None = None) -> list[str]:
    if robust is not None:
        a = 0.0 if dist is None else dist.leader_accel_max
        lead = "a leader at constant speed (a_0 = 0)" if not a > 0.0 else (
            f"every leader with |a_0(k)| <= {a:g} m/s^2 at every step (any sequence)")
        what = ("the product set P of the certificate's robust_set (one polygon per vehicle)" if robust.kind ==
                "vehicle_polytopes" else "the joint polytope P of the certificate's robust_set (one polytope over "
                "the whole state)")
        return [f"{what} is invariant for {lead}: "
                "trajectories from P (from the start box s* box) stay in P and in the box; they converge to 0 while "
                "the leader cruises (the box claim's decrease)"]
    if dist is None or not dist.leader_accel_max > 0.0:
        words = ["the leader at constant speed (a_0 = 0 at every step): nothing is claimed for a leader that "
                 "accelerates or brakes"]
    else:
        words = [f"the leader's acceleration |a_0(k)| <= {dist.leader_accel_max:g} m/s^2 at every step (any "
                 "sequence): trajectories from the certified set stay in it; they converge to 0 while the leader "
                 "cruises (a_0 = 0)"]
    if dist is not None and dist.velocity_max > 0.0:
        words.append(f"every speed error disturbed by at most {dist.velocity_max:g} m/s per step")
    return words


def _gap_words(safety: Safety | None, lower: np.ndarray | None, gap: float | None) -> str:
    if safety is None:
        if lower is None:
            return "no headway declared: 'in the box' is not 'collision-free'"
        lo = float(np.min(lower))
        return (f"no headway declared: 'in the box' bounds every spacing error below by {lo:.4g} m, which is "
                f"'collision-free' only where the headway exceeds {-lo:.4g} m")
    if gap is None:
        return f"headway d = {safety.headway:g} m; no gap is guaranteed (no certified set)"
    need = "" if safety.min_gap is None else (
        f" (required minimum gap g = {safety.min_gap:g} m: {'met' if gap >= safety.min_gap else 'NOT met'})")
    return f"headway d = {safety.headway:g} m: every gap p_(i-1) - p_i stays >= {gap:.4g} m{need}"


def guarantee(report: VerificationReport, lower: np.ndarray, dt: float | None,
              dist: Disturbance | None, safety: Safety | None, problem: Problem | None,
              options: VerifyOptions, controller: CompiledNetwork | None = None,
              upper: np.ndarray | None = None, robust: RobustSetGuarantee | None = None) -> Guarantee:
    """The report's ``guarantee`` (module doc).  ``lower``: the region's lower bounds (n,); ``dt`` [s] for a
    platoon (None for a linear system); ``problem``: the compiled certificate where the minimum-gap MILP may
    run (None: the box's bound); ``controller`` and ``upper`` (n,): where given for a platoon declaring the
    leader's bound, the physics ceiling beside it (``verifier.claims.disturbance_gain``); ``robust``: where the
    certificate declares a ``robust_set``, its summary (``verifier.claims.robust_set_proof.summary``): the start
    set and the minimum gap are then P's."""
    roa = report.region_of_attraction
    platoon = dt is not None
    gap = None
    if robust is not None:
        gap = robust.min_gap_m if robust.proven and report.verified else None
    elif safety is not None and roa is not None:
        spacing = float(np.min(lower[safety.spacing]))
        if problem is not None and problem.safety is not None:
            spacing = min_spacing_error(problem, roa.rho, options)
        gap = safety.headway + spacing
    words = _leader_words(dist, robust) if platoon else ["the linear system as given: no disturbance is modelled"]
    disturbance_words = len(words)
    words.append("no sensing noise: every controller reads its exact error state")
    if platoon:
        words.append(f"the nominal model x_i(k+1) = A x_i + B (u_(i-1) - u_i), dt = {dt:g} s (double integrators, "
                     "no actuator lag or delay, u clamped as the certificate says); the guarantee holds at the "
                     "sample times")
        words.append(_gap_words(safety, lower[0::2], gap))
    certified = report.verified and (roa is not None or (robust is not None and robust.proven))
    if not certified:
        words.insert(0, "nothing is guaranteed: the certificate is not verified with a certified set")
    ceiling = None
    if platoon and dist is not None and dist.leader_accel_max > 0.0 and controller is not None and upper is not None:
        ceiling = leader_ceiling(controller, dt, lower, upper, dist.leader_accel_max,  # type: ignore[arg-type]
                                 certified)
    free = None
    if gap is not None:
        free = gap > 0.0 and (safety is None or safety.min_gap is None or gap >= safety.min_gap)
    start_scale, start_box = (None, None) if roa is None else (roa.start_scale, roa.start_box)
    if robust is not None:
        start_scale = start_box = None
        if robust.proven and report.verified and upper is not None:
            s = robust.start_scale
            start_scale = s
            start_box = StartBox(lower=[float(v) for v in s * lower], upper=[float(v) for v in s * upper])
    ultimate = None
    if certified and platoon and problem is not None and problem.ultimate is not None:
        ultimate = ultimate_bound(problem, report, dt, options)  # type: ignore[arg-type]
        if ultimate is not None:
            words.insert(disturbance_words, ultimate_words(ultimate))  # after what it assumes of d
    return Guarantee(
        leader_accel_max=0.0 if dist is None else dist.leader_accel_max,
        velocity_disturbance_max=0.0 if dist is None else dist.velocity_max,
        start_scale=start_scale, start_box=start_box, robust_set=robust,
        min_gap_m=gap, headway_m=None if safety is None else safety.headway,
        required_gap_m=None if safety is None else safety.min_gap, collision_free=free, assumptions=words,
        leader_ceiling=ceiling, ultimate=ultimate,
    )
