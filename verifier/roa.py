"""The certified region of attraction ``{x : V(x) <= rho}``, rho = min of V on the region's boundary.

For V without biases, ``V(t x) = t V(x)``: the set is star-shaped, and it lies inside the box (a point
outside would have a boundary point ``t x``, t < 1, with ``V = t V(x) < rho``).  With decrease verified on
the box it is forward invariant and every trajectory from it converges exponentially to the origin
(positivity gives ``V >= eps1 ||x||_1``).  rho is a proven lower bound: the min over faces of
``-(upper bound of max -V)`` from HiGHS (30 s per face at most, and ``time_limit_s`` in all when set).
Where V has biases no claim is made.
"""

from __future__ import annotations

import time

import numpy as np

from verifier.certificate import Certificate
from verifier.encoding import Encoder
from verifier.forward import lyapunov_values
from verifier.highs_backend import SolveOptions, solve_milp
from verifier.milp import MilpBuilder
from verifier.results import RegionOfAttraction, VerifyOptions
from verifier.splitting import contains_origin, slab_boxes

SAMPLES = 20000
FACE_TIME_LIMIT_S = 30.0


def min_lyapunov_on_box(cert: Certificate, lo: np.ndarray, hi: np.ndarray, options: VerifyOptions,
                        time_limit_s: float = FACE_TIME_LIMIT_S) -> float | None:
    """A proven lower bound on ``min V`` over the box (None if HiGHS proved nothing)."""
    builder = MilpBuilder()
    enc = Encoder(builder, options.bounds, options.reduce_binaries)
    x = builder.add_vars(lo, hi)
    V, _ = enc.network(cert.lyapunov.arrays(), cert.lyapunov.activation.slope, x, lo, hi, "lyapunov(x)", -1.0)
    milp = builder.build(V.scale(-1.0))
    result = solve_milp(milp, SolveOptions(time_limit_s=time_limit_s, threads=options.threads))
    return None if result.upper_bound is None else -result.upper_bound


def region_of_attraction(cert: Certificate, options: VerifyOptions) -> RegionOfAttraction | None:
    """rho and the sampled fraction of the box inside ``{V <= rho}``; None when no claim can be made."""
    lower, upper = cert.region.arrays()
    if cert.lyapunov.has_bias or not contains_origin(lower, upper):
        return None
    faces = slab_boxes(lower, upper, 1.0)
    budget = FACE_TIME_LIMIT_S * len(faces) if options.time_limit_s is None else options.time_limit_s
    deadline = time.perf_counter() + budget
    values = []
    for lo, hi in faces:
        remaining = deadline - time.perf_counter()
        if remaining <= 0:
            return None
        values.append(min_lyapunov_on_box(cert, lo, hi, options, min(FACE_TIME_LIMIT_S, remaining)))
    if any(v is None for v in values) or not values:
        return None
    rho = float(min(values))
    if rho <= 0.0:
        return None
    rng = np.random.default_rng(0)
    X = rng.uniform(lower, upper, size=(SAMPLES, lower.shape[0]))
    fraction = float(np.mean(lyapunov_values(cert, X) <= rho))
    return RegionOfAttraction(
        rho=rho,
        box_fraction=fraction,
        claim=(
            "{x : V(x) <= rho} lies in the box, is forward invariant and converges exponentially to 0 "
            f"(box_fraction from {SAMPLES} uniform samples, seed 0)"
        ),
    )
