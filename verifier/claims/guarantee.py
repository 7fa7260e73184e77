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
"""

from __future__ import annotations

import math

import numpy as np

from verifier.claims.disturbance_gain import leader_ceiling
from verifier.compiled.disturbance import Disturbance, Safety
from verifier.compiled.problem import CompiledNetwork, Problem
from verifier.compiled.scaling import normalised
from verifier.encoding.milp import MilpBuilder
from verifier.encoding.network import Encoder
from verifier.options import VerifyOptions
from verifier.results import Guarantee, RobustSetGuarantee, StartBox, VerificationReport
from verifier.solvers.highs_backend import HighsSolver, SolveOptions, SolveStatus

MAX_GAP_MILPS = 20
"""Vehicles whose smallest spacing error is bounded by MILP (the first ones; the box's bound for the rest)."""
GAP_TIME_LIMIT_S = 60.0
"""Seconds per minimum-gap MILP."""


def min_spacing_error(problem: Problem, rho: float, options: VerifyOptions) -> float:
    """A proven lower bound [m] on ``min_i min x_i1`` over ``{x in box : V(x) <= rho}`` (``rho`` in V's units,
    ``problem`` a platoon with ``safety``): per vehicle the MILP of the module doc, else its box bound."""
    assert problem.safety is not None
    idx = problem.safety.spacing
    bound = float(np.min(problem.lower[idx]))
    units, normal = normalised(problem)
    c, level = units.x_scale, rho / units.v_scale
    tol = options.claim.tolerance
    best = np.inf
    for j in idx[:MAX_GAP_MILPS]:
        builder = MilpBuilder()
        enc = Encoder(builder, options.encoding.bounds, options.encoding.reductions)
        x = builder.add_vars(normal.lower, normal.upper)
        V = normal.lyapunov
        Vx, _ = enc.network(V.layers, V.negative_slope, x, normal.lower, normal.upper, "lyapunov(x)", -1.0)
        builder.add_constraints(Vx, -np.inf, level)
        result = HighsSolver(options.execution.verbose).solve(
            builder.build(x.rows(np.array([j])).scale(-1.0)),
            SolveOptions(time_limit_s=GAP_TIME_LIMIT_S, threads=options.execution.threads))
        if result.status is not SolveStatus.OPTIMAL or result.upper_bound is None:
            best = min(best, float(normal.lower[j]))  # not proven: the box's bound
            continue
        best = min(best, max(-(result.upper_bound + tol), float(normal.lower[j])))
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
    return Guarantee(
        leader_accel_max=0.0 if dist is None else dist.leader_accel_max,
        velocity_disturbance_max=0.0 if dist is None else dist.velocity_max,
        start_scale=start_scale, start_box=start_box, robust_set=robust,
        min_gap_m=gap, headway_m=None if safety is None else safety.headway,
        required_gap_m=None if safety is None else safety.min_gap, collision_free=free, assumptions=words,
        leader_ceiling=ceiling,
    )
