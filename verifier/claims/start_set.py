"""The start set: the largest box ``s * region`` inside the certified set, s* proven by MILP (issue 22).

A user reads a certificate as: *every start with each coordinate within s* of its bound converges and stays
in the box* (in the system's own words: ``verifier.report_words``).  The certified set is
``{x : V(x) <= rho}`` under the box claim (``verifier.claims.roa``: rho = min of V on the box boundary, so the set
lies in the box) and ``{x in region : V(x) <= rho}`` under the sublevel
claim (``verifier.claims.sublevel``).  Both contain ``s * region`` (s in [0, 1], the region containing 0) exactly
when ``max_{s region} V <= rho``.

* V bias-free (positively homogeneous): ``max_{s region} V = s max_region V``, so
  ``s* = min(1, rho / max_region V)``.  One MILP gives an upper bound U of ``max V`` (HiGHS's dual bound),
  widened by the claim's tolerance (in the normalised units of ``verifier.compiled.scaling``, where V and the box are
  about 1) because HiGHS's bounds hold only up to its feasibility tolerances; an upper bound of the max
  gives a lower bound of s*, rounded down.
* V with biases: bisection on s (``BISECTION_STEPS``), s accepted where the widened upper bound of
  ``max_{s region} V`` is at most rho.

Either way the s returned is proven (a lower bound of the true s*); 0 when nothing is proven.
"""

from __future__ import annotations

import math
import time

import numpy as np

from verifier.compiled.problem import Problem
from verifier.encoding.milp import MilpBuilder
from verifier.encoding.network import Encoder
from verifier.encoding.splitting import contains_origin
from verifier.options import VerifyOptions
from verifier.results import RegionOfAttraction, StartBox
from verifier.solvers.highs_backend import HighsSolver, SolveOptions, SolveStatus

MILP_TIME_LIMIT_S = 30.0
"""At most this many seconds per ``max V`` MILP (and ``time_limit_s`` in all, when set)."""

BISECTION_STEPS = 12
"""Bisection steps on s for V with biases (s* to 2^-12)."""


def max_lyapunov_on_box(problem: Problem, lower: np.ndarray, upper: np.ndarray, options: VerifyOptions,
                        time_limit_s: float = MILP_TIME_LIMIT_S) -> float | None:
    """A proven upper bound on ``max V`` over the box ``[lower, upper]`` (shapes ``(n,)``, V's units), None
    if HiGHS proved nothing in time.  Not widened: the caller adds its tolerance."""
    builder = MilpBuilder()
    enc = Encoder(builder, options.encoding.bounds, options.encoding.reductions)
    x = builder.add_vars(lower, upper)
    V = problem.lyapunov
    out, _ = enc.network(V.layers, V.negative_slope, x, lower, upper, "lyapunov(x)", 1.0)
    result = HighsSolver(options.execution.verbose).solve(
        builder.build(out), SolveOptions(time_limit_s=time_limit_s, threads=options.execution.threads)
    )
    if result.status is not SolveStatus.OPTIMAL or result.upper_bound is None:
        return None
    return float(result.upper_bound)


def start_scale(problem: Problem, rho: float, options: VerifyOptions) -> float:
    """s*: a proven lower bound on the largest ``s`` in [0, 1] with ``max_{s region} V <= rho``.

    ``problem`` and ``rho`` in the normalised units (``verifier.compiled.scaling``: V and the box about 1, so the
    claim's ``tolerance`` is the right widening of HiGHS's bounds).  0 when nothing is proven (the region
    does not contain 0, rho is not positive, or the MILPs ran out of time)."""
    lower, upper = problem.lower, problem.upper
    if not rho > 0.0 or not contains_origin(lower, upper):
        return 0.0
    tol = options.claim.tolerance
    limit = options.search.time_limit_s
    deadline = time.perf_counter() + (MILP_TIME_LIMIT_S * (BISECTION_STEPS + 1) if limit is None else limit)

    def bound(s: float) -> float | None:
        remaining = deadline - time.perf_counter()
        if remaining <= 0.0:
            return None
        ub = max_lyapunov_on_box(problem, s * lower, s * upper, options, min(MILP_TIME_LIMIT_S, remaining))
        return None if ub is None else math.nextafter(ub + tol, math.inf)

    if not problem.lyapunov.has_bias:
        U = bound(1.0)
        if U is None or not U > 0.0:
            return 0.0
        return min(1.0, math.nextafter(rho / U, -math.inf))
    full = bound(1.0)
    if full is not None and full <= rho:
        return 1.0
    lo, hi = 0.0, 1.0
    for _ in range(BISECTION_STEPS):
        mid = 0.5 * (lo + hi)
        ub = bound(mid)
        if ub is not None and ub <= rho:
            lo = mid
        else:
            hi = mid
    return lo


def start_words(s: float, lower: np.ndarray, upper: np.ndarray) -> str:
    """The start set in plain words (bounds in the certificate's units); ``verifier.report_words`` rewrites it
    in the system's own words (state names, units) once the certificate is known."""
    parts = [f"[{a:.4g}, {b:.4g}]" for a, b in zip(s * lower, s * upper, strict=True)]
    if len(parts) > 8:  # a long platoon: each distinct interval once, with how many coordinates have it
        counts: dict[str, int] = {}
        for p in parts:
            counts[p] = counts.get(p, 0) + 1
        parts = [p if k == 1 else f"{p} x {k}" for p, k in counts.items()]
    box = ", ".join(parts)
    return (f"every start with each coordinate within s* = {s:.4g} of its bound ({box}) converges to 0 and stays "
            "in the box")


def with_start_set(roa: RegionOfAttraction, problem: Problem, normalised: Problem,
                   options: VerifyOptions) -> RegionOfAttraction:
    """``roa`` (rho in ``normalised``'s units) with s*, the start box in ``problem``'s (the certificate's)
    units, and the sentence a user reads."""
    s = start_scale(normalised, roa.rho, options)
    lower, upper = problem.lower, problem.upper
    return roa.model_copy(update={
        "start_scale": s,
        "start_box": StartBox(lower=[float(v) for v in s * lower], upper=[float(v) for v in s * upper]),
        "start_claim": start_words(s, lower, upper) if s > 0.0 else "no start set proven",
    })
