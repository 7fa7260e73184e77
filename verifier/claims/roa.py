"""The certified region of attraction ``{x : V(x) <= rho}``, rho = min of V on the region's boundary.

For V without biases, ``V(t x) = t V(x)``: the set is star-shaped, and it lies inside the box (a point
outside would have a boundary point ``t x``, t < 1, with ``V = t V(x) < rho``).  With decrease verified on
the box it is forward invariant and every trajectory from it converges exponentially to the origin
(positivity gives ``V >= eps1 ||x||_1``).  rho is a proven lower bound: the min over faces of
``-(upper bound of max -V)`` from HiGHS (30 s per face at most, and ``time_limit_s`` in all when set),
lowered by the claim's ``tolerance`` (in the normalised units ``verify`` passes, where V's scale on the box is
about 1): HiGHS's dual bounds hold only up to its feasibility tolerances, which a big-M model can turn into
a bound slightly above the true minimum.  Where V has biases, the origin is not strictly inside the box
(``verifier.claims.stage``, rule 4), or rho minus the tolerance is not positive, no claim is made.
"""

from __future__ import annotations

import time

import numpy as np

from verifier.compiled.problem import Problem
from verifier.encoding.milp import MilpBuilder
from verifier.encoding.network import Encoder
from verifier.encoding.splitting import origin_off_interior, slab_boxes
from verifier.options import VerifyOptions
from verifier.results import RegionOfAttraction
from verifier.solvers.highs_backend import HighsSolver, SolveOptions

SAMPLES = 20000
FACE_TIME_LIMIT_S = 30.0


def min_lyapunov_on_box(problem: Problem, lower: np.ndarray, upper: np.ndarray, options: VerifyOptions,
                        time_limit_s: float = FACE_TIME_LIMIT_S) -> float | None:
    """A proven lower bound on ``min V`` over the box (None if HiGHS proved nothing)."""
    builder = MilpBuilder()
    enc = Encoder(builder, options.encoding.bounds, options.encoding.reductions)
    x = builder.add_vars(lower, upper)
    V = problem.lyapunov
    out, _ = enc.network(V.layers, V.negative_slope, x, lower, upper, "lyapunov(x)", -1.0)
    milp = builder.build(out.scale(-1.0))
    result = HighsSolver(options.execution.verbose).solve(
        milp, SolveOptions(time_limit_s=time_limit_s, threads=options.execution.threads)
    )
    return None if result.upper_bound is None else -result.upper_bound


def region_of_attraction(problem: Problem, options: VerifyOptions) -> RegionOfAttraction | None:
    """rho and the sampled fraction of the box inside ``{V <= rho}``; None when no claim can be made."""
    lower, upper = problem.lower, problem.upper
    if problem.lyapunov.has_bias or origin_off_interior(lower, upper) is not None:  # claim stage, rule 4
        return None
    faces = slab_boxes(lower, upper, 1.0)
    limit = options.search.time_limit_s
    budget = FACE_TIME_LIMIT_S * len(faces) if limit is None else limit
    deadline = time.perf_counter() + budget
    values = []
    for lo, hi in faces:
        remaining = deadline - time.perf_counter()
        if remaining <= 0:
            return None
        values.append(min_lyapunov_on_box(problem, lo, hi, options, min(FACE_TIME_LIMIT_S, remaining)))
    if any(v is None for v in values) or not values:
        return None
    rho = float(min(values)) - options.claim.tolerance
    if rho <= 0.0:
        return None
    rng = np.random.default_rng(0)
    X = rng.uniform(lower, upper, size=(SAMPLES, lower.shape[0]))
    fraction = float(np.mean(problem.V(X) <= rho))
    return RegionOfAttraction(
        rho=rho,
        box_fraction=fraction,
        claim=(
            "{x : V(x) <= rho} lies in the box, is forward invariant and converges exponentially to 0 "
            f"(box_fraction from {SAMPLES} uniform samples, seed 0)"
        ),
    )
