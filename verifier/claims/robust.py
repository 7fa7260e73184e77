"""The robust claim (issue 30): ``S = {x in region : V(x) <= rho}`` is invariant whatever the leader does.

A platoon that declares a disturbance (``verifier.compiled.disturbance``: ``|a_0| <= a_max`` for the leader,
optionally ``|w_i| <= w_max`` on every speed error) with the sublevel claim (``verifier.claims.sublevel``) claims,
besides positivity on the region and the nominal decrease ``V(f(x)) <= (1 - eps2) V(x)`` on S (``a_0 = 0``:
convergence while the leader cruises), for every x in S and every admissible d:

* ``robust_invariance``: ``f(x, d)`` in the region      2n MILPs ``max f_j(x, d) - upper_j``, ``max lower_j -
                                                        f_j(x, d)`` over x in S, d in the disturbance box
* ``robust_level``:      ``V(f(x, d)) <= rho``            one MILP ``max V(f(x, d)) - rho`` over the same
* ``robust_decrease``:   ``V(f(x, d)) <= (1 - r) V(x)``   only with the claim's ``ultimate: {level, rate: r}``: one
                         where ``level <= V(x) <= rho``   MILP ``max V(f(x, d)) - (1 - r) V(x)`` over x in the region
                                                          with ``level <= V(x) <= rho`` (V(x) encoded exactly: both
                                                          rows need it) and d in its box

Together: ``f(x, d)`` is in S, so S is robustly invariant: a trajectory that starts in S stays in S (and in
the box) under every leader with ``|a_0(k)| <= a_max``; with ``robust_decrease`` every such trajectory also
enters the ultimate set ``U`` in bounded time and stays there (``verifier.claims.guarantee``).  d is a bounded
MILP variable: ``f`` is affine in d (``f(x, d) = A x + B u(x) + E d``), and ``V(f(x, d))`` is not convex in d
in general, so the MILP searches the whole box of d, not its corners.

**Verdicts** (as the sublevel claim's invariance): solved in the normalised units (``verifier.compiled.scaling``:
the box and V about 1, d divided by the state's unit); ``verified`` only where HiGHS proves every max to be
``<= -tolerance`` (normalised, so V's units times V's scale: the verdict is unchanged when V and rho are
scaled together); ``violated`` by a pair (x, d) with x in S (float64) and a float64 violation > 0, which
``verifier.claims.stage.settle`` keeps only beyond its rounding error (``robust_margin``); ``unknown``
otherwise.  A sampling pass (the sublevel claim's samples of S, each with the disturbances of
``verifier.compiled.disturbance.grid``) runs first.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from verifier.claims.level_point import into_level
from verifier.claims.rechecked_solve import SolveTally, solve_rechecked
from verifier.claims.sublevel import _sublevel_x, _successor, in_sublevel, sample_sublevel
from verifier.compiled.disturbance import grid
from verifier.compiled.problem import Problem
from verifier.compiled.roundoff import SAFETY, UNIT_ROUNDOFF, abs_forward, problem_depth
from verifier.compiled.scaling import Units, normalise
from verifier.encoding.milp import Expr, Milp, MilpBuilder
from verifier.encoding.network import Encoder
from verifier.encoding.operators import interval_affine
from verifier.options import VerifyOptions
from verifier.results import ConditionResult, Status

ROBUST_INVARIANCE = "robust_invariance"
"""The report's key for ``f(x, d)`` in the region for x in S and every admissible d."""
ROBUST_LEVEL = "robust_level"
"""The report's key for ``V(f(x, d)) <= rho`` for x in S and every admissible d."""
ROBUST_DECREASE = "robust_decrease"
"""The report's key for ``V(f(x, d)) <= (1 - rate) V(x)`` on ``level <= V(x) <= rho`` (the claim's ``ultimate``)."""
ROBUST_CONDITIONS = (ROBUST_INVARIANCE, ROBUST_LEVEL, ROBUST_DECREASE)


@dataclass(frozen=True)
class RobustMilp:
    """One MILP over (x, d): ``milp``'s columns ``[:n]`` are x, ``d_cols`` (shape ``(p,)``) are d."""

    name: str
    milp: Milp
    n: int
    d_cols: np.ndarray


def _disturbed_successor(problem: Problem, method: str, reductions: bool, deadline: float | None,
                         shell: bool = False
                         ) -> tuple[MilpBuilder, Encoder, Expr, np.ndarray, np.ndarray, np.ndarray, Expr]:
    """The builder with x in S (``shell``: in ``level <= V(x) <= rho``), d in its box and ``f(x, d)``:
    ``(builder, enc, f(x, d), lo, hi, d_cols, V(x))``."""
    dist = problem.disturbance
    if dist is None:
        raise ValueError("the problem declares no disturbance (system.leader_accel_max)")
    if shell and problem.ultimate is None:
        raise ValueError("the problem has no ultimate bound (claim.ultimate)")
    floor = problem.ultimate[0] if shell and problem.ultimate is not None else None
    builder, enc, x, Vx = _sublevel_x(problem, method, reductions, deadline, floor=floor)
    x_nom, nlo, nhi = _successor(enc, problem, x, method)
    first = builder.num_cols
    d = builder.add_vars(-dist.bound, dist.bound)
    x_next = x_nom + d.affine(dist.E)
    elo, ehi = interval_affine(dist.E, np.zeros(problem.state_dim), -dist.bound, dist.bound)
    nlo, nhi = nlo + elo, nhi + ehi
    if method != "ibp":
        slo, shi = builder.interval(x_next)
        nlo, nhi = np.maximum(nlo, slo), np.minimum(nhi, shi)
    return builder, enc, x_next, nlo, nhi, np.arange(first, first + dist.bound.shape[0]), Vx


def build_robust_level(problem: Problem, method: str = "lp", reductions: bool = True,
                       deadline: float | None = None) -> RobustMilp:
    """``max V(f(x, d)) - rho`` over x in S and d in the disturbance box."""
    builder, enc, x_next, nlo, nhi, cols, _ = _disturbed_successor(problem, method, reductions, deadline)
    V = problem.lyapunov
    V_next, _ = enc.network(V.layers, V.negative_slope, x_next, nlo, nhi, "lyapunov(f(x, d))", 1.0)
    assert problem.level is not None
    objective = V_next + Expr.constant(np.array([-problem.level]))
    return RobustMilp(ROBUST_LEVEL, builder.build(objective), problem.state_dim, cols)


def build_robust_decrease(problem: Problem, method: str = "lp", reductions: bool = True,
                          deadline: float | None = None) -> RobustMilp:
    """``max V(f(x, d)) - (1 - rate) V(x)`` over x in the region with ``level <= V(x) <= rho`` and d in the
    disturbance box (the claim's ultimate bound)."""
    builder, enc, x_next, nlo, nhi, cols, Vx = _disturbed_successor(problem, method, reductions, deadline, True)
    V = problem.lyapunov
    V_next, _ = enc.network(V.layers, V.negative_slope, x_next, nlo, nhi, "lyapunov(f(x, d))", 1.0)
    assert problem.ultimate is not None
    objective = V_next + Vx.scale(-(1.0 - problem.ultimate[1]))
    return RobustMilp(ROBUST_DECREASE, builder.build(objective), problem.state_dim, cols)


def build_robust_invariance(problem: Problem, coordinate: int, upper_side: bool, method: str = "lp",
                            reductions: bool = True, deadline: float | None = None) -> RobustMilp:
    """``max f_j(x, d) - upper_j`` (``upper_side``) or ``max lower_j - f_j(x, d)``, j = ``coordinate``."""
    builder, _, x_next, _, _, cols, _ = _disturbed_successor(problem, method, reductions, deadline)
    row = x_next.rows(np.array([coordinate]))
    if upper_side:
        objective = row + Expr.constant(np.array([-problem.upper[coordinate]]))
    else:
        objective = row.scale(-1.0) + Expr.constant(np.array([problem.lower[coordinate]]))
    side = "<= upper" if upper_side else ">= lower"
    return RobustMilp(f"f_{coordinate}(x, d) {side}", builder.build(objective), problem.state_dim, cols)


def robust_violation(problem: Problem, condition: str, X: np.ndarray, D: np.ndarray) -> np.ndarray:
    """The float64 violation at the pairs ``(X[k], D[k])`` (shapes ``(batch, n)``, ``(batch, p)``): ``V(f(x, d))
    - rho`` (``robust_level``, V's units), ``V(f(x, d)) - (1 - rate) V(x)`` (``robust_decrease``, V's units) or
    ``max_j max(f_j - upper_j, lower_j - f_j)`` (state units)."""
    F = problem.f_disturbed(X, D)
    if condition == ROBUST_LEVEL:
        assert problem.level is not None
        return problem.V(F) - problem.level
    if condition == ROBUST_DECREASE:
        assert problem.ultimate is not None
        return problem.V(F) - (1.0 - problem.ultimate[1]) * problem.V(X)
    return np.maximum(F - problem.upper, problem.lower - F).max(axis=1)


def robust_margin(problem: Problem, condition: str, X: np.ndarray, D: np.ndarray) -> np.ndarray:
    """The rounding error of ``robust_violation`` (``verifier.compiled.roundoff``'s bound, with ``|E| |d|`` added to
    the successor's magnitude): a float64 violation at most this is round-off: shape ``(batch,)``."""
    X, D = np.atleast_2d(X), np.atleast_2d(D)
    assert problem.disturbance is not None and problem.level is not None
    absU = np.concatenate([abs_forward(problem.controller, np.abs(X[:, idx])) for idx in problem.inputs], axis=1)
    nxt = np.abs(X) @ np.abs(problem.A).T + absU @ np.abs(problem.B).T + np.abs(D) @ np.abs(problem.disturbance.E).T
    if condition == ROBUST_LEVEL:
        mag = abs_forward(problem.lyapunov, nxt)[:, 0] + abs(problem.level)
    elif condition == ROBUST_DECREASE:
        mag = abs_forward(problem.lyapunov, nxt)[:, 0] + abs_forward(problem.lyapunov, np.abs(X))[:, 0]
    else:
        mag = (nxt + np.maximum(np.abs(problem.lower), np.abs(problem.upper))).max(axis=1)
    nu = (problem_depth(problem) + D.shape[1]) * UNIT_ROUNDOFF
    return SAFETY * nu / (1.0 - nu) * mag


def _in_domain(problem: Problem, condition: str, X: np.ndarray) -> np.ndarray:
    """Which rows of ``X`` (``(batch, n)``) lie where ``condition`` is claimed: S, or S's shell ``V >= level``
    for ``robust_decrease`` (float64): shape ``(batch,)``."""
    inside = in_sublevel(problem, X)
    if condition == ROBUST_DECREASE:
        assert problem.ultimate is not None
        inside = inside & (problem.V(X) >= problem.ultimate[0])
    return inside


@dataclass
class _Tally(SolveTally):
    """What one condition's sampling and MILPs established (normalised units)."""

    best: float = -np.inf
    point: tuple[np.ndarray, np.ndarray] | None = None
    notes: list[str] = field(default_factory=list)

    def offer(self, problem: Problem, condition: str, x: np.ndarray, d: np.ndarray) -> None:
        """Keep ``(x, d)`` if x lies in S (float64; for ``robust_decrease`` with ``V(x) >= level``) and its
        violation beats the best so far."""
        if not _in_domain(problem, condition, x[None, :])[0]:
            return
        value = float(robust_violation(problem, condition, x[None, :], d[None, :])[0])
        if value > self.best:
            self.best, self.point = value, (x, d)

    @property
    def refuted(self) -> bool:
        return self.point is not None and self.best > 0.0


def _solve(built: RobustMilp, problem: Problem, condition: str, cutoff: float, options: VerifyOptions,
           deadline: float | None, tally: _Tally) -> None:
    """Solve one MILP (``verifier.claims.rechecked_solve``), re-check its (x, d), update ``tally``."""
    dist = problem.disturbance
    assert dist is not None

    def recheck(solution: np.ndarray) -> bool:
        x = into_level(problem, solution[: built.n])
        d = np.clip(solution[built.d_cols], -dist.bound, dist.bound)
        before = tally.best
        tally.offer(problem, condition, x, d)
        return tally.best > 0.0 and tally.best > before

    solve_rechecked(built.milp, cutoff, options, deadline, recheck, tally)


def _result(condition: str, tally: _Tally, original: Problem, units: Units, tol: float, options: VerifyOptions,
            elapsed: float, note: str) -> ConditionResult:
    """The verdict in the certificate's units: (x, d) re-evaluated in float64 on ``original``."""
    c = units.x_scale
    scale = c if condition == ROBUST_INVARIANCE else units.v_scale
    x = d = value = None
    if tally.point is not None:
        x, d = tally.point[0] * c, tally.point[1] * c
        if _in_domain(original, condition, x[None, :])[0]:
            value = float(robust_violation(original, condition, x[None, :], d[None, :])[0])
    violated = value is not None and value > 0.0
    bound = None if not np.isfinite(tally.bound) else float(tally.bound) * scale
    listed = None if x is None or value is None else [float(v) for v in x]
    common = dict(mode=options.claim.mode, tolerance=-tol * scale, scale=scale, binaries=tally.binaries,
                  nodes=tally.nodes, subproblems=tally.solved, bounds=options.encoding.bounds,
                  solve_time_s=elapsed, max_violation=value, upper_bound=bound,
                  counterexample=listed if violated else None, worst_point=None if violated else listed,
                  disturbance=None if d is None or value is None else [float(v) for v in d])
    what, proven, where = {
        ROBUST_INVARIANCE: ("f(x, d) leaves the region",
                            "f(x, d) - upper and lower - f(x, d) <= -tolerance for every coordinate", "V(x) <= rho"),
        ROBUST_LEVEL: ("V(f(x, d)) exceeds rho", "V(f(x, d)) - rho <= -tolerance", "V(x) <= rho"),
        ROBUST_DECREASE: ("V(f(x, d)) exceeds (1 - rate) V(x)", "V(f(x, d)) - (1 - rate) V(x) <= -tolerance",
                          "level <= V(x) <= rho"),
    }[condition]
    if violated:
        return ConditionResult(status=Status.VIOLATED, message=f"a point x of {{x in region : {where}}} and a "
                               f"disturbance d = (a_0, w) in its bounds where {what}; {note}", **common)
    if tally.proven and np.isfinite(tally.bound) and tally.bound <= -tol:
        return ConditionResult(status=Status.VERIFIED, message=f"proven {proven} for every x in {{x in region : "
                               f"{where}}} and every admissible d; {note}", **common)
    why = "time limit reached" if tally.ran_out else "not proven"
    return ConditionResult(status=Status.UNKNOWN, message=f"{why} for every admissible d; {note}",
                           ran_out="time_limit" if tally.ran_out else None, **common)


def robust_conditions(problem: Problem, units: Units, options: VerifyOptions) -> dict[str, ConditionResult]:
    """``robust_invariance`` and ``robust_level`` of ``problem`` (the certificate's units; ``units``: the exact
    normalised units to solve in); see the module doc."""
    normal = normalise(problem, units)
    dist = normal.disturbance
    assert dist is not None and normal.level is not None
    tol, limit = options.claim.tolerance, options.search.time_limit_s
    method, red = options.encoding.bounds, options.encoding.reductions
    prove = options.claim.mode == "prove"
    samples = sample_sublevel(normal)
    D = grid(dist)
    results: dict[str, ConditionResult] = {}
    conditions = ROBUST_CONDITIONS if normal.ultimate is not None else (ROBUST_INVARIANCE, ROBUST_LEVEL)
    for condition in conditions:
        started = time.perf_counter()
        deadline = None if limit is None else started + limit
        tally = _Tally()
        points = samples[_in_domain(normal, condition, samples)] if len(samples) else samples
        for d in D if len(points) else ():  # one disturbance at a time: memory of one batch of samples
            values = robust_violation(normal, condition, points, np.tile(d, (len(points), 1)))
            tally.offer(normal, condition, points[int(np.argmax(values))], d)
        what = "S" if condition != ROBUST_DECREASE else "S with V >= level"
        note = f"{len(points)} sampled points of {what} x {len(D)} disturbances checked first"
        if prove and tally.refuted:
            note = "found by sampling (no MILP solved)"
        elif condition == ROBUST_LEVEL:
            _solve(build_robust_level(normal, method, red, deadline), normal, condition, -tol, options, deadline,
                   tally)
        elif condition == ROBUST_DECREASE:
            _solve(build_robust_decrease(normal, method, red, deadline), normal, condition, -tol, options,
                   deadline, tally)
        else:
            for j in range(normal.state_dim):
                for side in (True, False):
                    if prove and tally.refuted:
                        break
                    _solve(build_robust_invariance(normal, j, side, method, red, deadline), normal, condition,
                           -tol, options, deadline, tally)
        results[condition] = _result(condition, tally, problem, units, tol, options,
                                     time.perf_counter() - started, note)
    return results
