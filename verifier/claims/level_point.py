"""A solver point moved into a sublevel set ``S = {x in region : V(x) <= level}``.

HiGHS returns points that satisfy ``V(x) <= level`` only to its feasibility tolerance; a point just outside S
is no counterexample, but the point of S next to it is one when the violation is real.  The sublevel claim and
the robust claim both move their solver points with :func:`into_level` before the float64 re-check, which alone
decides whether a point counts.

- V bias-free (positively homogeneous): along the ray, ``x * (level / V(x)) * (1 - 2^(k - 52))`` for
  k = 0, 4, 8, ..., 36, until the float64 ``V(x) <= level`` (round-off may leave the first scaling a few ulps
  above the level);
- V with biases: along the segment from the origin (clipped into the region) by ``PULL_BACK_STEPS``
  bisections, the farthest point with ``V <= level`` (issue 29: a point landing just above rho must not be
  dropped).
"""

from __future__ import annotations

import numpy as np

from verifier.compiled.problem import Problem

PULL_BACK_STEPS = 60
"""Bisection steps on the segment from the origin (2^-60 of its length: below float64's resolution)."""


def into_level(problem: Problem, x: np.ndarray) -> np.ndarray:
    """``x`` (shape ``(n,)``, ``problem``'s units) clipped into the region and, where ``V(x) > level``, moved
    into S as the module says; ``x`` unchanged (after clipping) where no move reaches S."""
    assert problem.level is not None
    x = np.clip(x, problem.lower, problem.upper)
    v = float(problem.V(x)[0])
    if not v > problem.level:
        return x
    if problem.lyapunov.has_bias:
        return _pulled_back(problem, x)
    for k in range(0, 40, 4):
        if not v > 0.0:
            break
        x = x * (problem.level / v) * (1.0 - 2.0 ** (k - 52))
        v = float(problem.V(x)[0])
        if not v > problem.level:
            break
    return x


def _pulled_back(problem: Problem, x: np.ndarray) -> np.ndarray:
    """The farthest point ``o + t (x - o)`` (o: the origin clipped into the region, t by ``PULL_BACK_STEPS``
    halvings) with ``V <= level``; ``x`` itself where V(o) is above the level too."""
    assert problem.level is not None
    o = np.clip(np.zeros_like(x), problem.lower, problem.upper)
    if float(problem.V(o)[0]) > problem.level:
        return x
    lo, hi = 0.0, 1.0
    for _ in range(PULL_BACK_STEPS):
        mid = 0.5 * (lo + hi)
        if float(problem.V(o + mid * (x - o))[0]) <= problem.level:
            lo = mid
        else:
            hi = mid
    return o + lo * (x - o)
