"""The product-set robust claim's proof (``verifier.claims.robust_set``): the MILPs, the verdicts, the summary.

Per vehicle i, in units ``z = s_i y`` (module doc of ``verifier.claims.robust_set``): one model with
``y in P_i / s_i`` and the clamped controller encoded once, then one solve per facet j (only the objective
changes) for ``max c_j . A z - (c_j . B) pi(z)``, and two solves for ``max / min pi`` over P_i, which are
vehicle i+1's predecessor range.  Identical polygons are solved once.
"""

from __future__ import annotations

import math
import time

import numpy as np

from verifier.claims.proven import resolution
from verifier.claims.robust_set import (
    GEOMETRY_TOL,
    ROBUST_SET_IN_BOX,
    ROBUST_SET_INVARIANCE,
    RobustSetCheck,
    _own_values,
    _VehicleBound,
    attack_bounds,
    excess_rounded_up,
    in_box_result,
    pow2_at_least,
    worst_point,
)
from verifier.compiled.problem import CompiledNetwork
from verifier.encoding.conditions import encode_copy
from verifier.encoding.milp import Expr, Milp, MilpBuilder
from verifier.encoding.network import Encoder
from verifier.options import VerifyOptions
from verifier.results import ConditionResult, RobustSetGuarantee, Status
from verifier.solvers.highs_backend import HighsSolver, SolveOptions, SolveStatus


class _Tally:
    def __init__(self) -> None:
        self.nodes = self.binaries = self.solved = 0
        self.ran_out = False


def _scale(lo: np.ndarray, hi: np.ndarray) -> float:
    """P_i's power-of-two scale from its extent ``lo``, ``hi`` (2,)."""
    return pow2_at_least(float(np.max(np.maximum(-lo, hi))))


def _vehicle_model(check: RobustSetCheck, i: int, options: VerifyOptions, lo: np.ndarray, hi: np.ndarray
                   ) -> tuple[Milp, np.ndarray, tuple[np.ndarray, float], float]:
    """P_i's model in y units: ``(milp with a zero objective, y's coefficients (2, cols), (u's coefficients
    (cols,), u's constant), s)``."""
    sets, pi = check.sets, check.controller
    lo, hi = lo[i], hi[i]  # every polygon's extent, computed once by the caller
    s = _scale(lo, hi)
    pad = 1e-6 * np.maximum(np.abs(lo), np.abs(hi)) / s + 1e-12
    ylo, yhi = lo / s - pad, hi / s + pad
    builder = MilpBuilder()
    enc = Encoder(builder, options.encoding.bounds, options.encoding.reductions)  # type: ignore[arg-type]
    y = builder.add_vars(ylo, yhi)
    builder.add_constraints(y.affine(sets.C), -np.inf, sets.b[i] / s)
    layers = ((pi.layers[0][0] * s, pi.layers[0][1]),) + pi.layers[1:]  # pi(s y): exact, s a power of two
    scaled = CompiledNetwork(layers, pi.negative_slope, pi.clamp)
    # the controller copy of every other claim (encode_copy: its clamp and graph-hull rows), as a network: its LP
    # bounds see the polygon's rows, so a clamp inactive on P_i costs no binary (the univariate graph, whose
    # breakpoints come from the box, cost one per MILP: 3,400 binaries and 4.8x the time at N = 100)
    u, _, _, _ = encode_copy(enc, scaled, None, y, ylo, yhi, "pi(z)")
    milp = builder.build(Expr(np.zeros((1, builder.num_cols)), np.zeros(1)))  # objectives set per solve
    n = milp.num_cols
    return milp, y.padded(n), (u.padded(n)[0], float(u.const[0])), s


def _solve_all(milp: Milp, objectives: list[tuple[np.ndarray, float]], options: VerifyOptions,
               deadline: float | None, tally: _Tally) -> list[tuple[float | None, np.ndarray | None]]:
    """``max c . cols + offset`` on ``milp`` for each objective, one model re-costed in place
    (``HighsSolver.solve_objectives``): per objective (the widened proven bound or None, the solver's point)."""
    left = None if deadline is None else max(deadline - time.perf_counter(), 1e-3)
    results = HighsSolver(verbose=options.execution.verbose).solve_objectives(
        milp, objectives, SolveOptions(time_limit_s=left, threads=options.execution.threads))
    out: list[tuple[float | None, np.ndarray | None]] = []
    for result in results:
        tally.solved += 1
        tally.nodes += result.nodes
        tally.binaries += milp.num_binaries
        if result.status is SolveStatus.TIME_LIMIT:
            tally.ran_out = True
        bound = None
        if result.status is SolveStatus.OPTIMAL and result.upper_bound is not None:
            b = result.upper_bound
            bound = math.nextafter(b + resolution(b), math.inf)
        out.append((bound, result.solution))
    return out


def proven_bounds(check: RobustSetCheck, options: VerifyOptions, deadline: float | None, tally: _Tally
                  ) -> tuple[list[_VehicleBound | None], list[np.ndarray | None]]:
    """Per vehicle the proven ``own`` bounds (None where a solve proved nothing), its predecessor range, and
    the solvers' points (for the counterexample search)."""
    sets, dt = check.sets, check.dt
    C = sets.C
    A_rows = np.stack([C[:, 0], C[:, 0] * dt + C[:, 1]], axis=1)  # c_j . A
    lo, hi = sets.extent()
    cache: dict[bytes, tuple[np.ndarray | None, float | None, float | None, list[np.ndarray]]] = {}
    per: list[tuple[np.ndarray | None, float | None, float | None, list[np.ndarray]]] = []
    for i in range(check.vehicles):
        key = sets.b[i].tobytes()
        if key not in cache:
            milp, Ycoef, (ucoef, uconst), s = _vehicle_model(check, i, options, lo, hi)
            own = np.empty(C.shape[0])
            pts: list[np.ndarray] = []
            k = C[:, 1] * dt / s  # (c_j A z - c_jB pi(z)) / s
            objectives = [(A_rows[j] @ Ycoef - k[j] * ucoef, -k[j] * uconst) for j in range(C.shape[0])]
            objectives += [(ucoef, uconst), (-ucoef, -uconst)]
            answers = _solve_all(milp, objectives, options, deadline, tally)
            for j, (bound, sol) in enumerate(answers[:-2]):
                own[j] = math.nextafter(bound * s, math.inf) if bound is not None else np.inf
                if sol is not None:
                    pts.append(np.clip(sol[:2] * s, sets.vertices[i].min(0), sets.vertices[i].max(0)))
            ok = all(bound is not None for bound, _ in answers[:-2])
            (u_top, sol_hi), (u_low, sol_lo) = answers[-2:]
            for sol in (sol_hi, sol_lo):
                if sol is not None:
                    pts.append(sol[:2] * s)
            cache[key] = (own if ok else None, u_top, None if u_low is None else -u_low, pts)
        per.append(cache[key])
    out: list[_VehicleBound | None] = []
    for i, (own, _, _, _) in enumerate(per):
        if i == 0:
            u_hi, u_lo = check.a_max, -check.a_max
        else:
            u_hi, u_lo = per[i - 1][1], per[i - 1][2]
        if own is None or u_hi is None or u_lo is None:
            out.append(None)
            continue
        out.append(_VehicleBound(own, np.zeros((own.shape[0], 2)), u_hi, u_lo, None, None))
    return out, [np.array(p[3]) if p[3] else None for p in per]


def _totals(check: RobustSetCheck, vb: _VehicleBound, i: int) -> np.ndarray:
    """``bound_ij - b_ij`` (rounded up) for every facet j of vehicle i."""
    cB = check.sets.C[:, 1] * check.dt
    total = vb.own + np.where(cB >= 0.0, cB * vb.u_hi, cB * vb.u_lo)
    return excess_rounded_up(total, check.sets.b[i])


def _in_box(check: RobustSetCheck, options: VerifyOptions, started: float) -> ConditionResult:
    lo, hi = check.sets.extent()
    half = np.maximum(-check.lower, check.upper).reshape(-1, 2)
    over = np.maximum(hi - check.upper.reshape(-1, 2), check.lower.reshape(-1, 2) - lo) / half  # (N, 2)
    i, k = (int(t) for t in np.unravel_index(int(np.argmax(over)), over.shape))
    return in_box_result(over, options, started, check.vehicles, "every vertex of every P_i",
                         f"a vertex of vehicle {i + 1}'s polygon", lambda: _vertex_outside(check, i, k))


def _vertex_outside(check: RobustSetCheck, i: int, k: int) -> tuple[np.ndarray, float, str] | None:
    """Vehicle i's vertex (pulled strictly inside) farthest outside the box along coordinate k, the others at 0
    (float64): ``(x, excess, message)``, or None where it is not outside."""
    V = check.sets.vertices[i] * (1.0 - 2.0 ** -30)
    outside = np.maximum(V[:, k] - check.upper[2 * i + k], check.lower[2 * i + k] - V[:, k])
    x = np.zeros(2 * check.vehicles)
    x[2 * i: 2 * i + 2] = V[int(np.argmax(outside))]
    value = float(check.violation(ROBUST_SET_IN_BOX, x[None], np.zeros(1))[0])
    if not (value > 0.0 and check.inside(x[None])[0]):
        return None
    return x, value, (f"vehicle {i + 1}'s polygon reaches {value:.4g} beyond the box "
                      f"({'e_p' if k == 0 else 'e_v'}; a point of P, float64)")


def _violated(check: RobustSetCheck, x: np.ndarray, a0: float, value: float, i: int, why: str,
              common: dict) -> ConditionResult:
    return ConditionResult(status=Status.VIOLATED, max_violation=value, counterexample=[float(t) for t in x],
                           disturbance=[float(a0)] + [0.0] * check.vehicles, **common,
                           message=f"a state of P and a_0 = {a0:.6g} m/s^2 where vehicle {i + 1}'s next state "
                                   f"leaves P by {value:.4g} (float64 re-checked; {why})")


def robust_set_results(check: RobustSetCheck, options: VerifyOptions, deadline: float | None
                       ) -> dict[str, ConditionResult]:
    """``robust_set_invariance`` and ``robust_set_in_box`` (``verifier.claims.robust_set``'s module doc)."""
    started = time.perf_counter()
    out = {ROBUST_SET_IN_BOX: _in_box(check, options, started)}
    started = time.perf_counter()
    common: dict = dict(mode=options.claim.mode, tolerance=options.claim.tolerance, scale=1.0,
                        bounds=options.encoding.bounds)
    attacked = attack_bounds(check)
    x, a0, value, i = worst_point(check, attacked)
    if value > check.margin(ROBUST_SET_INVARIANCE, x, a0):
        out[ROBUST_SET_INVARIANCE] = _violated(check, x, a0, value, i, "found by the attack, no MILP solved",
                                               dict(common, solve_time_s=time.perf_counter() - started, subproblems=0))
        return {ROBUST_SET_INVARIANCE: out[ROBUST_SET_INVARIANCE], ROBUST_SET_IN_BOX: out[ROBUST_SET_IN_BOX]}
    tally = _Tally()
    proven, points = proven_bounds(check, options, deadline, tally)
    lo, hi = check.sets.extent()
    worst, worst_at, failed = -np.inf, 0, []
    for i, vb in enumerate(proven):
        if vb is None:
            failed.append(i)
            continue
        s = _scale(lo[i], hi[i])
        tol = options.claim.tolerance * s * np.hypot(check.sets.C[:, 0], check.sets.C[:, 1])
        margin = _totals(check, vb, i) + tol
        if float(margin.max()) > worst:
            worst, worst_at = float(margin.max()), i
        if np.any(margin > 0.0):
            failed.append(i)
    stats = dict(common, solve_time_s=time.perf_counter() - started, nodes=tally.nodes, binaries=tally.binaries,
                 subproblems=tally.solved, ran_out="time_limit" if tally.ran_out and failed else None)
    if not failed:
        out[ROBUST_SET_INVARIANCE] = ConditionResult(
            status=Status.VERIFIED, upper_bound=worst, **stats,
            message=(f"{tally.solved} MILPs over the {check.vehicles} polygons (each facet's max over P_i plus the "
                     f"predecessor's range; |a_0| <= {check.a_max:g} m/s^2 for vehicle 1): every facet holds with "
                     f"tolerance {options.claim.tolerance:g} of P_i's scale; closest at vehicle {worst_at + 1}"))
    else:
        _with_solver_points(check, attacked, points)
        x, a0, value, i = worst_point(check, attacked)
        why = (f"vehicle {failed[0] + 1}'s facet bounds exceed its offsets" if proven[failed[0]] is not None
               else f"vehicle {failed[0] + 1}'s MILPs proved nothing in time")
        if value > check.margin(ROBUST_SET_INVARIANCE, x, a0):
            out[ROBUST_SET_INVARIANCE] = _violated(check, x, a0, value, i, why, stats)
        else:
            out[ROBUST_SET_INVARIANCE] = ConditionResult(
                status=Status.UNKNOWN, upper_bound=None if worst == -np.inf else worst, **stats,
                message=f"not proven: {why} (tolerance included); no float64 counterexample found")
    return {ROBUST_SET_INVARIANCE: out[ROBUST_SET_INVARIANCE], ROBUST_SET_IN_BOX: out[ROBUST_SET_IN_BOX]}


def _with_solver_points(check: RobustSetCheck, attacked: list[_VehicleBound], points: list[np.ndarray | None]
                        ) -> None:
    """Add the solvers' own points (pulled strictly inside) to the attack's candidates, in place."""
    for i, P in enumerate(points):
        if P is None:
            continue
        Z = P * (1.0 - 2.0 ** -30)
        Z = Z[check.sets.slack(_alone(check, i, Z)) < 0.0]
        if Z.shape[0] == 0:
            continue
        own = _own_values(check, Z)
        best = own.max(axis=0)
        better = best > attacked[i].own
        attacked[i].own = np.where(better, best, attacked[i].own)
        attacked[i].own_z = np.where(better[:, None], Z[np.argmax(own, axis=0)], attacked[i].own_z)
        if i + 1 < len(attacked):
            u = check.controller(Z)[:, 0]
            nxt = attacked[i + 1]
            if u.max() > nxt.u_hi:
                nxt.u_hi, nxt.u_hi_z = float(u.max()), Z[int(np.argmax(u))]
            if u.min() < nxt.u_lo:
                nxt.u_lo, nxt.u_lo_z = float(u.min()), Z[int(np.argmin(u))]


def _alone(check: RobustSetCheck, i: int, Z: np.ndarray) -> np.ndarray:
    """Rows of Z (k, 2) as vehicle i's state, the others at 0: (k, 2N)."""
    X = np.zeros((Z.shape[0], 2 * check.vehicles))
    X[:, 2 * i: 2 * i + 2] = Z
    return X


def summary(check: RobustSetCheck, verified: bool, headway: float | None) -> RobustSetGuarantee:
    """What P guarantees in metres: per-vehicle start scales, spacing and speed-error ranges, s*."""
    scales = check.sets.start_scales(check.lower, check.upper) * (1.0 - 4.0 * 2.0 ** -53)
    lo, hi = check.sets.extent()
    pad = GEOMETRY_TOL * np.maximum(-check.lower, check.upper).reshape(-1, 2)  # vertex rounding, outwards
    lo, hi = lo - pad, hi + pad
    s = float(scales.min())
    return RobustSetGuarantee(
        facets=int(check.sets.C.shape[0]), proven=verified, start_scale=s,
        vehicle_start_scales=[float(v) for v in scales],
        spacing_min_m=[float(v) for v in lo[:, 0]], spacing_max_m=[float(v) for v in hi[:, 0]],
        speed_error_min_mps=[float(v) for v in lo[:, 1]], speed_error_max_mps=[float(v) for v in hi[:, 1]],
        min_gap_m=None if headway is None or not verified else float(headway + lo[:, 0].min()),
    )
