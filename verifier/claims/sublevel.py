"""The sublevel-set claim (issue 22): decrease and invariance on ``S = {x in region : V(x) <= rho}``.

A certificate with ``claim: {kind: "sublevel", rho}`` claims positivity on the whole region (proven by the
ordinary path, ``verifier.strategies.monolithic``) and, on S,

* decrease:   ``V(f(x)) <= (1 - eps2) V(x)``      MILP ``max V(f(x)) - (1 - eps2) V(x)`` s.t. ``V(x) <= rho``
* invariance: ``f(x)`` in the region              2n MILPs ``max f_j(x) - upper_j``, ``max lower_j - f_j(x)``
                                                  s.t. ``V(x) <= rho``

Then S is forward invariant (``V(f(x)) <= V(x) <= rho`` and ``f(x)`` in the region) and every trajectory
from S converges to 0 (``V >= eps1 ||x||_1``).  This follows Yang et al., "Lyapunov-stable neural control
for state and output feedback" (ICML 2024): the decrease needs to hold only on the sublevel set.

**The level as a constraint.** V(x) is encoded as in the box decrease (``verifier.encoding.network``, objective sign
-1): where its last hidden layer is relaxed (``y >= sigma(z)`` for positive output weights) the encoded value
is at least V(x), and V(x) itself is attainable, so the row ``V(x) <= rho`` admits exactly the points of S
(and the ``-(1 - eps2) V(x)`` term is exact as before).  The row is added before the controller and
``V(f(x))`` are encoded, so the LP bound tightening of those layers uses it (soundly: it is valid on S).

**Verdicts** (the rules of ``verifier.strategies.monolithic``): every MILP is solved in the normalised units
(``verifier.compiled.scaling``; rho is divided by V's unit like V), those of S's own box where S lies well inside
the region (``level_box``: positivity bounds S by ``||x||_1 <= rho / eps1``), so that the tolerance follows
the level claimed, not V's scale on the whole box.  A counterexample must lie in S: the solver's
point is clipped into the box and, where its V exceeds rho by the solver's tolerance, pulled back onto the
level set (along its ray where V is bias-free, by bisection on the segment from the origin where it has
biases); it counts only when its float64 re-evaluation on the
certificate as given has ``V(x) <= rho`` and a violation > 0.  The decrease is ``verified`` when HiGHS proves
the max <= the tolerance; its claim is a rate (``verifier.claims.proven.decrease_claim``) where V is bias-free and
the closed loop is positively homogeneous on a hole ``h * region`` that lies in S (``h <= s*``, the start
scale): points of S off the hole have ``V >= h min_{faces} V >= h eps1' r``.  Invariance is ``verified`` only
when HiGHS proves every ``f_j(x) - upper_j`` and ``lower_j - f_j(x)`` to be ``<= -tolerance`` (so f(x) lies
in the region itself, with HiGHS's 1e-9 slack to spare), ``violated`` by a point of S whose successor leaves
the region in float64, ``unknown`` otherwise.  A sampling pass (``SAMPLES`` points of S, seeded) runs first;
its points are checked the same way.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from verifier.claims.level_point import into_level
from verifier.claims.proven import decrease_claim, smallest_nonzero_bound
from verifier.claims.rechecked_solve import SolveTally, solve_rechecked
from verifier.claims.start_set import start_scale
from verifier.compiled.problem import Problem
from verifier.compiled.scaling import Units, choose_units, normalise
from verifier.encoding.conditions import controller_outputs
from verifier.encoding.milp import Expr, Milp, MilpBuilder
from verifier.encoding.network import Encoder
from verifier.encoding.operators import EncodingStats, interval_affine
from verifier.encoding.splitting import homogeneous_scale
from verifier.encoding.sublevel_model import sublevel_rows
from verifier.options import VerifyOptions
from verifier.progress import Progress
from verifier.results import ConditionResult, ProvenClaim, RegionOfAttraction, Status

INVARIANCE = "invariance"
"""The report's key for the invariance condition (``f(x)`` in the region for x in S)."""

SAMPLES = 20000
"""Seeded samples of S checked in float64 before the MILPs (and for the region's box fraction)."""

MIN_TOLERANCE = 1e-8
"""The tightest tolerance (normalised units) the decrease asks of HiGHS (as ``verifier.strategies.monolithic``)."""


SHRINK = 0.25
"""S is solved on its own box (``level_box``) where that box is below this share of the region's size."""


Box = tuple[np.ndarray, np.ndarray]


@dataclass(frozen=True)
class SublevelMilp:
    """One MILP over S: ``milp``'s columns ``[:n]`` are x; ``name`` says which (``decrease``, ``f_3 <= upper``)."""

    name: str
    milp: Milp
    n: int
    stats: EncodingStats


def _sublevel_x(problem: Problem, method: str, reductions: bool, deadline: float | None, domain: Box | None = None,
                floor: float | None = None) -> tuple[MilpBuilder, Encoder, Expr, Expr]:
    """The builder with x in ``domain`` (default: the region; any box that contains S), V(x) encoded and the
    row ``V(x) <= rho``: ``(builder, enc, x, V(x))``.  ``floor``: the row ``floor <= V(x) <= rho`` instead,
    with V(x) encoded exactly (a lower row needs the true V, not the relaxation that only bounds it below)."""
    if problem.level is None:
        raise ValueError("the problem has no sublevel claim (level)")
    lower, upper = (problem.lower, problem.upper) if domain is None else domain
    return sublevel_rows(problem.lyapunov, lower, upper, method, reductions, deadline, problem.level, floor)


def _successor(enc: Encoder, problem: Problem, x: Expr, method: str, domain: Box | None = None
               ) -> tuple[Expr, np.ndarray, np.ndarray]:
    """``f(x) = A x + B u(x)`` and its bounds (interval, intersected with the symbolic ones unless ibp), for x
    in ``domain`` (default: the region)."""
    lower, upper = (problem.lower, problem.upper) if domain is None else domain
    n = problem.state_dim
    u, ulo, uhi = controller_outputs(enc, problem, x, lower, upper)
    x_next = x.affine(problem.A) + u.affine(problem.B)
    AB = np.hstack([problem.A, problem.B])
    nlo, nhi = interval_affine(AB, np.zeros(n), np.concatenate([lower, ulo]), np.concatenate([upper, uhi]))
    if method != "ibp":
        slo, shi = enc.builder.interval(x_next)
        nlo, nhi = np.maximum(nlo, slo), np.minimum(nhi, shi)
    return x_next, nlo, nhi


def build_sublevel_decrease(problem: Problem, method: str = "lp", reductions: bool = True,
                            deadline: float | None = None, domain: Box | None = None) -> SublevelMilp:
    """``max V(f(x)) - (1 - eps2) V(x)`` over x in the region with ``V(x) <= level`` (paper eq. 7b on S);
    ``domain``: a box containing S that x is bounded by (default: the region)."""
    builder, enc, x, Vx = _sublevel_x(problem, method, reductions, deadline, domain)
    x_next, nlo, nhi = _successor(enc, problem, x, method, domain)
    V = problem.lyapunov
    V_next, _ = enc.network(V.layers, V.negative_slope, x_next, nlo, nhi, "lyapunov(f(x))", 1.0)
    objective = V_next + Vx.scale(-(1.0 - problem.eps2))
    return SublevelMilp("decrease", builder.build(objective), problem.state_dim, enc.stats)


def build_invariance(problem: Problem, coordinate: int, upper_side: bool, method: str = "lp",
                     reductions: bool = True, deadline: float | None = None, domain: Box | None = None
                     ) -> SublevelMilp:
    """``max f_j(x) - upper_j`` (``upper_side``) or ``max lower_j - f_j(x)`` over S, j = ``coordinate``
    (the region's bounds, whatever box ``domain`` bounds x by)."""
    builder, enc, x, _ = _sublevel_x(problem, method, reductions, deadline, domain)
    x_next, _, _ = _successor(enc, problem, x, method, domain)
    row = x_next.rows(np.array([coordinate]))
    if upper_side:
        objective = row + Expr.constant(np.array([-problem.upper[coordinate]]))
        name = f"f_{coordinate} <= upper"
    else:
        objective = row.scale(-1.0) + Expr.constant(np.array([problem.lower[coordinate]]))
        name = f"f_{coordinate} >= lower"
    return SublevelMilp(name, builder.build(objective), problem.state_dim, enc.stats)


def in_sublevel(problem: Problem, X: np.ndarray) -> np.ndarray:
    """Whether each row of ``X`` (shape ``(batch, n)``) lies in S: in the region and ``V(x) <= level``."""
    X = np.atleast_2d(np.asarray(X, dtype=np.float64))
    inside = np.all((problem.lower <= X) & (problem.upper >= X), axis=1)
    return inside & (problem.V(X) <= problem.level)


def invariance_violation(problem: Problem, X: np.ndarray) -> np.ndarray:
    """``max_j max(f_j(x) - upper_j, lower_j - f_j(x))`` (state units; > 0: f(x) leaves the region), ``(batch,)``."""
    F = problem.f(X)
    return np.maximum(F - problem.upper, problem.lower - F).max(axis=1)


def sample_sublevel(problem: Problem, count: int = SAMPLES, seed: int = 0) -> np.ndarray:
    """Seeded points of S (shape ``(k, n)``, k <= count): uniform in the region, those above the level pulled
    along their ray onto it where V is bias-free (a scale in [0, 1] keeps them in the region), else dropped."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(problem.lower, problem.upper, size=(count, problem.state_dim))
    if not problem.lyapunov.has_bias:
        v = problem.V(X)
        over = v > problem.level
        X[over] *= (problem.level / v[over])[:, None] * rng.uniform(0.9, 1.0, size=(int(over.sum()), 1))
    return X[in_sublevel(problem, X)]


def _violation(problem: Problem, condition: str, X: np.ndarray) -> np.ndarray:
    return problem.decrease_violation(X) if condition == "decrease" else invariance_violation(problem, X)


def _refutes(problem: Problem, condition: str, x: np.ndarray) -> bool:
    """Whether ``x`` (shape ``(n,)``, ``problem``'s units) is a counterexample: in S and violating, in float64."""
    return bool(in_sublevel(problem, x)[0]) and float(_violation(problem, condition, x)[0]) > 0.0


@dataclass
class _Tally(SolveTally):
    """What the MILPs of one condition established (normalised units): the solves' tally and the best point."""

    best: float = -np.inf
    point: np.ndarray | None = None

    def offer(self, value: float, x: np.ndarray) -> None:
        if value > self.best:
            self.best, self.point = value, x


def _solve(built: SublevelMilp, problem: Problem, condition: str, cutoff: float, options: VerifyOptions,
           deadline: float | None, tally: _Tally) -> None:
    """Solve one MILP (``verifier.claims.rechecked_solve``), re-check its point in S, update ``tally``."""

    def recheck(solution: np.ndarray) -> bool:
        x = into_level(problem, solution[: built.n])
        if not in_sublevel(problem, x)[0]:
            return False
        value = float(_violation(problem, condition, x)[0])
        tally.offer(value, x)
        return value > 0.0

    solve_rechecked(built.milp, cutoff, options, deadline, recheck, tally)


def _result(condition: str, tally: _Tally, original: Problem, units: Units, tol: float, scale: float,
            options: VerifyOptions, elapsed: float, note: str) -> ConditionResult:
    """The verdict in the certificate's units: the point re-evaluated in float64 on ``original`` (S included)."""
    c = units.x_scale
    point = None if tally.point is None else tally.point * c
    value = None
    if point is not None:
        value = float(_violation(original, condition, point)[0])
        if not in_sublevel(original, point)[0]:
            value = None
    violated = value is not None and value > 0.0
    bound = None if not np.isfinite(tally.bound) else float(tally.bound) * scale
    listed = None if point is None or value is None else [float(v) for v in point]
    common = dict(mode=options.claim.mode, tolerance=tol * scale if condition == "decrease" else 0.0, scale=scale,
                  binaries=tally.binaries, nodes=tally.nodes, subproblems=tally.solved,
                  bounds=options.encoding.bounds, solve_time_s=elapsed, max_violation=value, upper_bound=bound,
                  counterexample=listed if violated else None, worst_point=None if violated else listed)
    if violated:
        return ConditionResult(status=Status.VIOLATED, message=f"a point of the sublevel set {note}", **common)
    limit = tol if condition == "decrease" else -tol
    if tally.proven and np.isfinite(tally.bound) and tally.bound <= limit:
        what = "proven max violation <= tolerance" if condition == "decrease" else (
            "proven f(x) - upper and lower - f(x) <= -tolerance for every coordinate: f(x) lies in the region")
        return ConditionResult(status=Status.VERIFIED, message=f"{what} on {{x in region : V(x) <= rho}}; {note}",
                               **common)
    why = "time limit reached" if tally.ran_out else "not proven"
    return ConditionResult(status=Status.UNKNOWN, message=f"{why} on the sublevel set; {note}",
                           ran_out="time_limit" if tally.ran_out else None, **common)


def _sublevel_statement(claim: ProvenClaim) -> ProvenClaim:
    return claim.model_copy(update={"statement": claim.statement.replace(
        "on the region", "on {x in the region : V(x) <= rho}")})


def level_box(problem: Problem, eps1_proven: float | None) -> Box | None:
    """A box that contains S, where it is well inside the region: positivity proven as ``V >= eps1' ||x||_1``
    on the region bounds every point of S by ``|x_j| <= ||x||_1 <= rho / eps1'`` (rounded up).  None where no
    ``eps1' > 0`` is proven or that box is not below ``SHRINK`` of the region's size (then the region's units
    serve; issue 29: a tiny rho must be solved in units of its own, not of V on the whole box)."""
    if problem.level is None or eps1_proven is None or not eps1_proven > 0.0:
        return None
    radius = math.nextafter(problem.level / eps1_proven, math.inf) * (1.0 + 1e-9)
    if radius >= SHRINK * float(np.max(np.maximum(np.abs(problem.lower), np.abs(problem.upper)))):
        return None
    return np.maximum(problem.lower, -radius), np.minimum(problem.upper, radius)


def level_units(problem: Problem, box: Box) -> tuple[Units, Problem, Box]:
    """The units of ``box`` (``verifier.compiled.scaling.choose_units`` on it: box and V there about 1), ``problem`` in
    them with its whole region (the invariance target), and ``box`` in them (what x is bounded by).  Raises
    ``ValueError`` where the units are not exact."""
    inner = dataclasses.replace(problem, lower=box[0], upper=box[1])
    units = choose_units(inner)
    ninner = normalise(inner, units)
    c = units.x_scale
    lower, upper = problem.lower / c, problem.upper / c
    if not (np.array_equal(lower * c, problem.lower) and np.array_equal(upper * c, problem.upper)):
        raise ValueError(f"the units x = {c:g} y are not exact for the region")
    return units, dataclasses.replace(ninner, lower=lower, upper=upper), (ninner.lower, ninner.upper)


def sublevel_conditions(problem: Problem, units: Units, options: VerifyOptions,
                        eps1_proven: float | None) -> dict[str, ConditionResult]:
    """The decrease and invariance conditions of the sublevel claim on ``problem`` (the certificate's units;
    ``units``: the exact normalised units of the region; ``eps1_proven``: positivity's proven eps1, for a
    rate).  Where S lies well inside the region (``level_box``) its MILPs are solved in the units of S's box,
    x bounded by that box."""
    normal = normalise(problem, units)
    assert normal.level is not None and problem.level is not None
    limit = options.search.time_limit_s
    tol = options.claim.tolerance
    hole = 0.0
    if not normal.lyapunov.has_bias:
        h = homogeneous_scale(normal, options.encoding.bounds)
        hole = min(h, start_scale(normal, normal.level, options)) if h > 0.0 else 0.0
    domain: Box | None = None
    box = level_box(problem, eps1_proven)
    if box is not None:
        try:
            units, normal, domain = level_units(problem, box)
        except ValueError:
            domain = None
    if hole > 0.0 and eps1_proven is not None and eps1_proven > 0.0 and problem.eps2 > 0.0:
        # the cap of verifier.strategies.monolithic_plan.claim_tolerance, for this hole
        r = smallest_nonzero_bound(problem)
        cap = 0.5 * options.claim.max_eps_loss * problem.eps2 * hole * eps1_proven * r / units.v_scale
        tol = min(tol, max(cap, MIN_TOLERANCE))
    samples = sample_sublevel(normal)
    results: dict[str, ConditionResult] = {}
    for condition in ("decrease", INVARIANCE):
        if options.execution.progress is not None:  # a job's progress names the condition being solved
            options.execution.progress(Progress(condition, 0.0, None, None, 0))  # type: ignore[arg-type]
        started = time.perf_counter()
        deadline = None if limit is None else started + limit
        tally = _Tally()
        values = _violation(normal, condition, samples) if len(samples) else np.zeros(0)
        if values.size:
            k = int(np.argmax(values))
            tally.offer(float(values[k]), samples[k])
        note = f"{len(samples)} sampled points of it checked first"
        if tally.point is not None and _refutes(problem, condition, tally.point * units.x_scale) \
                and options.claim.mode == "prove":
            note = "found by sampling (no MILP solved)"
        else:
            method, red = options.encoding.bounds, options.encoding.reductions
            if condition == "decrease":
                _solve(build_sublevel_decrease(normal, method, red, deadline, domain), normal, condition, tol,
                       options, deadline, tally)
            else:
                for j in range(normal.state_dim):
                    for side in (True, False):
                        if options.claim.mode == "prove" and tally.point is not None and _refutes(
                                problem, condition, tally.point * units.x_scale):
                            break
                        _solve(build_invariance(normal, j, side, method, red, deadline, domain), normal, condition,
                               -tol, options, deadline, tally)
        scale = units.v_scale if condition == "decrease" else units.x_scale
        result = _result(condition, tally, problem, units, tol, scale, options, time.perf_counter() - started, note)
        if condition == "decrease" and result.status is Status.VERIFIED and result.upper_bound is not None:
            proven = decrease_claim(problem, result.upper_bound, hole, eps1_proven)
            result = result.model_copy(update={"proven": _sublevel_statement(proven)})
        results[condition] = result
    return results


def sublevel_region(problem: Problem) -> RegionOfAttraction:
    """The certified set ``{x in region : V(x) <= rho}`` (rho in ``problem``'s units) and its sampled box fraction."""
    assert problem.level is not None
    rng = np.random.default_rng(0)
    X = rng.uniform(problem.lower, problem.upper, size=(SAMPLES, problem.state_dim))
    fraction = float(np.mean(problem.V(X) <= problem.level))
    return RegionOfAttraction(
        rho=problem.level, box_fraction=fraction,
        claim=("{x in the box : V(x) <= rho} (the sublevel claim) is forward invariant and converges exponentially "
               f"to 0 (box_fraction from {SAMPLES} uniform samples, seed 0)"),
    )
