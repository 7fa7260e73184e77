"""The robust claim of a separable certificate under the leader's motion (issue 30), from its parts.

Only vehicle 1 sees the leader: ``x_1(k+1) = A x_1 + B (a_0 - pi(x_1))``, ``|a_0| <= a_max``; every other
vehicle's error dynamics are the nominal ones.  With ``V = sum_i c_i W(x_i)`` and the nominal proof of
``verifier.strategies.compositional.milps`` (positivity on every box, the decrease proven as a rate ``1 - eps`` with eps
the
proven, possibly lowered, eps2, and the region's level rho from W's floors on the faces):

**The leader part** (one MILP in 3 variables, z and a_0, whatever N is):

    P_a(z, a_0) = W(A z + B (a_0 - pi(z))) - (1 - eps2) W(z) + Q_1 h(z) <= gamma
                  on B_1 x [-a_max, a_max]

(``Q_1``: the decay vehicle 1's nominal pair is proven with).  It replaces vehicle 1's nominal pair in the
theorem: summing it and the nominal pairs ``i >= 2`` with the weights c_i gives, as in
``verifier.strategies.compositional.proof``'s rate argument with vehicle 1's pair bound ``b_1`` replaced by 0,

    V(f(x, a_0)) - (1 - eps2) V(x) <= c_1 gamma + Delta' V(x),   Delta' <= Delta = eps2 - eps,

on the whole region, for every |a_0| <= a_max.  Hence for x in ``S = {x in region : V(x) <= rho}``:

    V(f(x, a_0)) <= (1 - eps) rho + c_1 gamma <= rho   whenever   c_1 gamma <= eps rho     (robust_level)

and ``f(x, a_0)`` lies in the box because ``{V <= rho}`` does (rho is below ``min_i c_i m_i``, W's floors on
the faces, and V is positively homogeneous: the star-shape argument of the nominal region)
(robust_invariance).  With ``a_0 = 0`` the nominal decrease holds as before.

**Tolerances.**  gamma is HiGHS's proven bound in the part's units (box and W about 1,
``verifier.compiled.separable_units``), widened by HiGHS's resolution there (``resolution``: ``MIN_TOLERANCE`` = 1e-8,
or its feasibility tolerance ``MIP_FEASIBILITY_TOL (1 + |bound|)`` where larger) and mapped back by the
exact power-of-two scale s; ``verified`` needs ``c_1 gamma <= eps rho`` (rounded up).  The tolerance is thus
relative to W's scale on vehicle 1's box, not to V's on the whole region: at N = 100 with decaying weights
rho is far below V's scale (``rho / c_1`` is vehicle 1's allowance), and a margin of V's scale would
refuse every a_max.  A leader part whose allowance ``eps rho / c_1`` is below ``MIN_TOLERANCE s`` cannot be
proven (HiGHS cannot tell it from 0): ``unknown`` or, where a state shows it, ``violated``.

**Counterexamples** are a state x in S (float64: in the box and ``V(x) <= rho``) and a leader acceleration
a_0, with ``V(f(x, a_0)) > rho`` or ``f(x, a_0)`` outside the box, re-evaluated in float64 here and kept by
the claim stage (``verifier.claims.stage.settle``) only beyond their rounding error
(``separable_robust_margin``).  Searched from the leader part's worst z (scaled onto ``c_1 W = rho``, the
other vehicles at 0) and seeded random states of S, each with a_0 on a grid of [-a_max, a_max].  A failed
leader part without such a state is ``unknown``: the part's bound is sufficient, not necessary.

A velocity disturbance on every vehicle is not taken here (``SeparableProblem.from_certificate`` refuses it in one
line): ``--strategy monolithic``.
"""

from __future__ import annotations

import math
import time

import numpy as np

from verifier.claims.proven import resolution
from verifier.claims.robust import ROBUST_INVARIANCE, ROBUST_LEVEL
from verifier.compiled.roundoff import SAFETY, UNIT_ROUNDOFF, abs_forward
from verifier.compiled.separable_parts import Part
from verifier.compiled.separable_problem import SeparableProblem
from verifier.encoding.milp import Milp, MilpBuilder
from verifier.encoding.network import Encoder
from verifier.options import VerifyOptions
from verifier.results import ConditionResult, PartResult, RegionOfAttraction, Status
from verifier.solvers.highs_backend import HighsSolver, SolveOptions, SolveStatus
from verifier.strategies.compositional.milps import _controller, pair_value

SAMPLES = 2048
"""Seeded random states of S tried by the counterexample search (besides the leader part's worst point)."""
RAYS = 720
"""Directions per searched vehicle (vehicle 1 and vehicle N alone on their level of S), refined twice."""
GRID = 9
"""Leader accelerations tried per state, evenly spaced on [-a_max, a_max]."""


# ---- float64 ---------------------------------------------------------------------------------------------

def f_leader(problem: SeparableProblem, X: np.ndarray, a0: np.ndarray) -> np.ndarray:
    """``f(x, a_0)``: the closed loop with the leader's acceleration ``a0`` (batch,) [m/s^2]: (batch, 2N)."""
    F = problem.f(X)
    F[:, 1] += problem.dt * np.asarray(a0, dtype=np.float64)
    return F


def leader_values(problem: SeparableProblem, Z: np.ndarray, a0: np.ndarray, q: float) -> np.ndarray:
    """``P_a(z, a_0)`` (module doc) at rows of Z (batch, 2) and a0 (batch,): shape (batch,)."""
    Z = np.atleast_2d(np.asarray(Z, dtype=np.float64))
    u = problem.controller(Z)[:, 0]
    nxt = np.stack([Z[:, 0] + problem.dt * Z[:, 1], Z[:, 1] + problem.dt * (np.asarray(a0) - u)], axis=1)
    value = problem.W(nxt)[:, 0] - (1.0 - problem.eps2) * problem.W(Z)[:, 0]
    return value + q * problem.h(Z)[:, 0] if q > 0.0 else value


def robust_violation(problem: SeparableProblem, condition: str, X: np.ndarray, a0: np.ndarray, rho: float
                     ) -> np.ndarray:
    """``V(f(x, a_0)) - rho`` (``robust_level``, V's units) or ``max_j max(f_j - upper_j, lower_j - f_j)``
    (``robust_invariance``, state units) at rows of X (batch, 2N), a0 (batch,): shape (batch,)."""
    F = f_leader(problem, np.atleast_2d(X), a0)
    if condition == ROBUST_LEVEL:
        return problem.V(F) - rho
    return np.maximum(F - problem.upper, problem.lower - F).max(axis=1)


def separable_robust_margin(problem: SeparableProblem, condition: str, x: np.ndarray, a0: float, rho: float
                            ) -> float:
    """The rounding error of ``robust_violation`` at one (x, a_0) (``verifier.compiled.roundoff``'s bound: the nominal
    decrease's magnitude plus the leader's term ``c_1 |W| (0, dt |a_0|)`` and rho)."""
    X = np.atleast_2d(np.asarray(x, dtype=np.float64))
    if condition == ROBUST_LEVEL:
        lead = abs_forward(problem.W, np.array([[0.0, problem.dt * abs(a0)]]))[0, 0]
        mag = float(problem.magnitude("decrease", X)[0]) + float(problem.weights[0]) * lead + abs(rho)
    else:
        F = np.abs(f_leader(problem, X, np.array([a0])))
        mag = float(F.max()) + float(np.maximum(np.abs(problem.lower), np.abs(problem.upper)).max())
    nu = (problem.depth + 2) * UNIT_ROUNDOFF
    return SAFETY * nu / (1.0 - nu) * mag


# ---- the leader part's MILP ------------------------------------------------------------------------------

def build_leader_part(problem: SeparableProblem, box: tuple[np.ndarray, np.ndarray], a_max: float, q: float,
                      method: str = "lp", reductions: bool = True) -> Milp:
    """``max P_a(z, a_0)`` over ``z in box``, ``|a_0| <= a_max`` (module doc); columns 0, 1: z, column 2: a_0."""
    pi = problem.controller
    builder = MilpBuilder()
    enc = Encoder(builder, method, reductions)  # type: ignore[arg-type]
    lo, hi = box
    x = builder.add_vars(np.append(lo, -a_max), np.append(hi, a_max))
    z, a = x.rows(slice(0, 2)), x.rows(slice(2, 3))
    uz, uzlo, uzhi = _controller(enc, pi, z, lo, hi, "pi(z)")
    du = (a + uz.scale(-1.0), -a_max - uzhi, a_max - uzlo)
    value = pair_value(problem, enc, method, z, lo, hi, du, q)
    return builder.build(value)


def leader_part(problem: SeparableProblem) -> Part:
    """Vehicle 1's nominal pair part (its decay Q_1 and its units)."""
    for p in problem.parts:
        if p.kind == "pair" and p.pred is None:
            return p if p.units is not None else problem.plan(p)
    raise ValueError("the compiled problem has no pair part for vehicle 1")


def solve_leader_part(problem: SeparableProblem, a_max: float, options: VerifyOptions,
                      time_limit_s: float | None) -> PartResult:
    """The leader part, solved in vehicle 1's pair units: ``upper_bound`` is gamma [W's units] (widened and
    rounded up, module doc; None where not proven), ``worst_z`` the solver's z (its a_0 in the message)."""
    started = time.perf_counter()
    part = leader_part(problem)
    assert part.units is not None
    units, nproblem = problem.in_units(part.units, "the leader part")
    c, s = units.x_scale, units.w_scale
    box = (part.box[0] / c, part.box[1] / c)
    milp = build_leader_part(nproblem, box, a_max / c, part.q, options.encoding.bounds, options.encoding.reductions)
    result = HighsSolver(verbose=options.execution.verbose).solve(
        milp, SolveOptions(time_limit_s=time_limit_s, threads=options.execution.threads))
    gamma = None
    if result.status is SolveStatus.OPTIMAL and result.upper_bound is not None:
        b = result.upper_bound
        gamma = math.nextafter((b + resolution(b)) * s, math.inf)
    z = a0 = value = None
    if result.solution is not None:
        zn = np.clip(result.solution[:2], *box)
        z = [float(v) for v in zn * c]
        a0 = float(np.clip(result.solution[2] * c, -a_max, a_max))
        value = float(leader_values(problem, np.array([z]), np.array([a0]), part.q)[0])
    status = Status.VERIFIED if gamma is not None else Status.UNKNOWN
    at = "" if a0 is None else f"; the solver's worst a_0 = {a0:.6g} m/s^2"
    msg = (f"proven max gamma {gamma:.6g} over |a_0| <= {a_max:g} m/s^2 (W's units; solved in units z = {c:g} y, "
           f"W = {s:g} W_n){at}" if gamma is not None else f"solver ended {result.raw_status}: no bound proven{at}")
    return PartResult(name="leader vehicle 1", kind="pair", vehicles=[1], status=status, q=part.q,
                      worst_value=value, upper_bound=gamma, worst_y=None, worst_z=z,
                      tolerance=0.0, binaries=milp.num_binaries, nodes=result.nodes,
                      solve_time_s=time.perf_counter() - started, message=msg)


# ---- the verdicts ----------------------------------------------------------------------------------------

def _decrease_eps(decrease: ConditionResult | None) -> float | None:
    """The proven rate eps of the nominal decrease (None where it is not proven as a rate)."""
    if decrease is None or decrease.status is not Status.VERIFIED or decrease.proven is None:
        return None
    eps = decrease.proven.eps
    return eps if eps is not None and eps > 0.0 else None


def _ray_states(problem: SeparableProblem, rho: float, vehicle: int, angles: np.ndarray) -> np.ndarray:
    """Vehicle ``vehicle`` (0-based) alone, along the directions ``angles`` [rad] of its box's half-widths, on
    ``c_j W = rho`` (W positively homogeneous; inside by 2^-40), the others at 0; kept where in S: (k, 2N)."""
    lo, hi = problem.box(vehicle)
    half = np.minimum(-lo, hi)
    D = np.stack([np.cos(angles) * half[0], np.sin(angles) * half[1]], axis=1)
    w = problem.W(D)[:, 0] * float(problem.weights[vehicle])
    D = D[w > 0.0] * (rho / w[w > 0.0])[:, None] * (1.0 - 2.0 ** -40)
    X = np.zeros((D.shape[0], problem.state_dim))
    X[:, 2 * vehicle: 2 * vehicle + 2] = D
    return _in_s(problem, X, rho)


def _in_s(problem: SeparableProblem, X: np.ndarray, rho: float) -> np.ndarray:
    inside = np.all((problem.lower <= X) & (problem.upper >= X), axis=1) & (problem.V(X) <= rho)
    return X[inside]


def _best(problem: SeparableProblem, X: np.ndarray, a_max: float, rho: float
          ) -> tuple[str, np.ndarray, float, float] | None:
    """The largest float64 violation over the states X and a_0 on the grid, or None where none is > 0."""
    best: tuple[str, np.ndarray, float, float] | None = None
    for a0 in a_max * np.linspace(-1.0, 1.0, GRID):
        A0 = np.full(X.shape[0], a0)
        for condition in (ROBUST_LEVEL, ROBUST_INVARIANCE):
            values = robust_violation(problem, condition, X, A0, rho) if X.shape[0] else np.zeros(0)
            k = int(np.argmax(values)) if values.size else -1
            if k >= 0 and values[k] > 0.0 and (best is None or values[k] > best[3]):
                best = (condition, X[k].copy(), float(a0), float(values[k]))
    return best


def search_counterexample(problem: SeparableProblem, a_max: float, rho: float, worst_z: list[float] | None,
                          seed: int = 0) -> tuple[str, np.ndarray, float, float] | None:
    """A state of S and a leader acceleration where a robust condition fails in float64 (module doc):
    ``(condition, x, a_0, violation)`` with the largest violation, or None.  Tried: vehicle 1 and vehicle N
    alone on their level ``c_j W = rho`` along ``RAYS`` directions, refined twice around the best direction;
    seeded random states of S pulled onto ``V = rho`` along their rays; the leader part's worst z."""
    rng = np.random.default_rng(seed)
    n = problem.state_dim
    X = rng.uniform(problem.lower, problem.upper, size=(SAMPLES, n))
    if worst_z is not None:
        X = np.vstack([X, np.concatenate([worst_z, np.zeros(n - 2)])[None, :]])
    v = problem.V(X)
    keep = v > 0.0
    X = _in_s(problem, X[keep] * np.minimum(1.0, rho / v[keep])[:, None] * (1.0 - 2.0 ** -40), rho)
    found = _best(problem, X, a_max, rho)
    for j in sorted({0, problem.vehicles - 1}):
        angles = np.linspace(-np.pi, np.pi, RAYS, endpoint=False)
        step = 2.0 * np.pi / RAYS
        for _ in range(3):
            R = _ray_states(problem, rho, j, angles)
            best = _best(problem, R, a_max, rho)
            if best is not None and (found is None or best[3] > found[3]):
                found = best
            if R.shape[0] == 0:
                break
            values = np.max([robust_violation(problem, ROBUST_LEVEL, R, np.full(R.shape[0], a0), rho)
                             for a0 in (-a_max, a_max)], axis=0)
            z = R[int(np.argmax(values)), 2 * j: 2 * j + 2]
            lo, hi = problem.box(j)
            centre = float(np.arctan2(z[1] / np.minimum(-lo, hi)[1], z[0] / np.minimum(-lo, hi)[0]))
            angles = centre + np.linspace(-step, step, RAYS // 8)
            step = 2.0 * step / (RAYS // 8)
    return found


def robust_results(problem: SeparableProblem, a_max: float, results: dict[str, ConditionResult],
                   region: RegionOfAttraction | None, options: VerifyOptions, deadline: float | None
                   ) -> dict[str, ConditionResult]:
    """``robust_invariance`` and ``robust_level`` (module doc) of ``problem`` under ``|a_0| <= a_max``, from the
    nominal ``results`` (positivity, decrease) and ``region`` (its rho)."""
    started = time.perf_counter()
    common = dict(mode=options.claim.mode, tolerance=0.0, scale=problem.v_scale, bounds=options.encoding.bounds)
    eps = _decrease_eps(results.get("decrease"))
    if region is None or eps is None or results.get("positivity") is None or (
            results["positivity"].status is not Status.VERIFIED):
        why = ("the robust claim needs the nominal proof (positivity, the decrease as a rate) and its region "
               "{V <= rho}, which were not established")
        return {c: ConditionResult(status=Status.UNKNOWN, message=why, solve_time_s=0.0, **common)
                for c in (ROBUST_INVARIANCE, ROBUST_LEVEL)}
    rho = region.rho
    left = None if deadline is None else max(deadline - time.perf_counter(), 1e-3)
    part = solve_leader_part(problem, a_max, options, left)
    c1 = float(problem.weights[0])
    budget = eps * rho
    need = None if part.upper_bound is None else math.nextafter(c1 * part.upper_bound, math.inf)
    stats = dict(binaries=part.binaries, nodes=part.nodes, subproblems=1, parts=[part])
    elapsed = time.perf_counter() - started
    if need is not None and need <= budget:
        msg = (f"compositional: the leader part (vehicle 1 with |a_0| <= {a_max:g} m/s^2) proves c_1 gamma = "
               f"{need:.4g} <= eps rho = {eps:.6g} * {rho:.4g} = {budget:.4g} (gamma widened by HiGHS's resolution "
               "in the part's units), so V(f(x, a_0)) <= (1 - eps) rho + c_1 gamma <= rho on S")
        level = ConditionResult(status=Status.VERIFIED, upper_bound=need - budget, solve_time_s=elapsed, message=msg,
                                **stats, **common)
        inv = ConditionResult(status=Status.VERIFIED, upper_bound=None, solve_time_s=0.0, subproblems=0, **common,
                              message=("follows from robust_level: f(x, a_0) lies in {V <= rho}, which lies in the "
                                       "box (rho below W's floors on the faces times c_i, V positively homogeneous)"))
        return {ROBUST_INVARIANCE: inv, ROBUST_LEVEL: level}
    found = search_counterexample(problem, a_max, rho, part.worst_z)
    elapsed = time.perf_counter() - started
    why = ("the leader part proved nothing in time" if need is None else
           f"the leader part's c_1 gamma = {need:.4g} exceeds eps rho = {budget:.4g}")
    out: dict[str, ConditionResult] = {}
    for condition in (ROBUST_INVARIANCE, ROBUST_LEVEL):
        if found is not None and found[0] == condition:
            _, x, a0, value = found
            out[condition] = ConditionResult(
                status=Status.VIOLATED, max_violation=value, counterexample=[float(t) for t in x],
                disturbance=[a0] + [0.0] * problem.vehicles, solve_time_s=elapsed, **stats, **common,
                message=(f"a state of S and a leader acceleration a_0 = {a0:.6g} m/s^2 where "
                         + ("V(f(x, a_0)) exceeds rho" if condition == ROBUST_LEVEL else "f(x, a_0) leaves the box")
                         + f" (float64 re-checked; {why}); compositional"))
        else:
            out[condition] = ConditionResult(
                status=Status.UNKNOWN, solve_time_s=elapsed, **stats, **common,
                message=(f"not proven: {why}; no float64 counterexample found ({SAMPLES} random states of S and "
                         f"vehicles 1 and N alone on {RAYS} rays, refined, x {GRID} leader accelerations); the leader "
                         "part is sufficient, not necessary"))
    return out
