"""What a ``verified`` answer proves, exactly: the certificate's claim, or it with a lowered eps (issue 15).

A MILP proves ``max L <= ub`` over the region, ``ub`` at most the tolerance (an *additive* slack in V's
units).  Where positive homogeneity holds the slack becomes a rate (derivation in docs/verifier.md):

* positivity, V bias-free, 0 in the region: every x != 0 is ``t y`` with ``t`` in [0, 1] and y on a face
  at a non-zero bound, where ``||y||_1 >= r`` (r = the smallest non-zero |bound|).  ``eps1 ||y||_1 - V(y)
  <= ub <= (ub / r) ||y||_1`` there, so ``V(x) >= (eps1 - ub / r) ||x||_1`` on the region.
* decrease, V bias-free, the closed loop homogeneous on ``H = s region`` (``verifier.encoding.splitting``), and
  positivity proven with ``eps1' > 0``: every x outside H, and every y on H's faces at non-zero bounds,
  is ``t z`` with z on the region's faces at non-zero bounds and ``t >= s``, so ``V >= s m`` there,
  m = ``max(eps1' r, rho)`` a lower bound of V on those faces (rho: the region of attraction's proven
  min of V on them, where computed).  So ``V(f) - (1 - eps2) V <= ub <= ub / (s m) V`` there, and inside
  H by homogeneity: decrease holds with ``eps2 - ub / (s m)``.

Otherwise only the additive form is claimed.  Every delta is rounded up, every eps down.
"""

from __future__ import annotations

import math

import numpy as np

from verifier.compiled.problem import Problem
from verifier.encoding.splitting import contains_origin
from verifier.results import ProvenClaim
from verifier.solvers.highs_backend import MIP_FEASIBILITY_TOL

MIN_TOLERANCE = 1e-8
"""The tightest tolerance, in units where the box and the value are about 1, that a MILP is asked to prove:
ten times HiGHS's ``mip_abs_gap``.  A claim that can absorb less than this cannot be proven by HiGHS."""


def resolution(bound: float) -> float:
    """What a proven HiGHS bound (in units where the problem is about 1) is widened by: its resolution
    ``MIN_TOLERANCE`` or its feasibility tolerance ``MIP_FEASIBILITY_TOL (1 + |bound|)``, the larger."""
    return max(MIN_TOLERANCE, MIP_FEASIBILITY_TOL * (1.0 + abs(bound)))


def div_up(a: float, b: float) -> float:
    """``a / b`` rounded towards +inf (a >= 0, b > 0)."""
    return math.nextafter(a / b, math.inf)


def sub_down(a: float, b: float) -> float:
    """``a - b`` rounded towards -inf."""
    return math.nextafter(a - b, -math.inf)


def smallest_nonzero_bound(problem: Problem) -> float:
    """r: the smallest non-zero |bound| of the region (0 if every bound is 0)."""
    b = np.abs(np.concatenate([problem.lower, problem.upper]))
    b = b[b > 0.0]
    return float(b.min()) if b.size else 0.0


def _homogeneous_box(problem: Problem) -> str | None:
    """Why no rate can be derived (None: V is bias-free and the region contains the origin)."""
    if problem.lyapunov.has_bias:
        return "V has biases"
    if not contains_origin(problem.lower, problem.upper):
        return "the region does not contain the origin"
    if smallest_nonzero_bound(problem) <= 0.0:
        return "the region is the origin"
    return None


def positivity_claim(problem: Problem, upper_bound: float) -> ProvenClaim:
    """The claim proven by ``max (eps1 ||x||_1 - V(x)) <= upper_bound`` over the problem's region (V's units)."""
    slack = max(float(upper_bound), 0.0)
    if slack == 0.0:
        return ProvenClaim(statement=f"V(x) >= {problem.eps1:.6g} ||x||_1 on the region, as stated",
                           eps=problem.eps1, delta=0.0, slack=0.0, as_stated=True)
    why = _homogeneous_box(problem)
    if why is None:
        delta = div_up(slack, smallest_nonzero_bound(problem))
        eps = sub_down(problem.eps1, delta)
        return ProvenClaim(
            statement=(f"V(x) >= {eps:.6g} ||x||_1 on the region (eps1 {problem.eps1:.6g} lowered by {delta:.3g}: "
                       f"the solver's bound {slack:.3g} over the smallest non-zero |bound|)"),
            eps=eps, delta=delta, slack=slack, as_stated=False,
        )
    return ProvenClaim(
        statement=f"V(x) >= {problem.eps1:.6g} ||x||_1 - {slack:.3g} on the region (additive only: {why})",
        slack=slack, as_stated=False,
    )


def decrease_claim(problem: Problem, upper_bound: float, homogeneous_scale: float,
                   eps1_proven: float | None, boundary_min_v: float | None = None) -> ProvenClaim:
    """The claim proven by ``max (V(f(x)) - (1 - eps2) V(x)) <= upper_bound`` over the region (V's units).

    ``homogeneous_scale``: s with the closed loop positively homogeneous on ``s * region`` (0: none);
    ``eps1_proven``: the eps1 positivity was proven with in the same run (None: not proven);
    ``boundary_min_v``: a proven lower bound of V on the faces at non-zero bounds (the region of
    attraction's rho), a better floor than ``eps1_proven * r`` where known.
    """
    slack = max(float(upper_bound), 0.0)
    if slack == 0.0:
        return ProvenClaim(statement=f"V(f(x)) <= (1 - {problem.eps2:.6g}) V(x) on the region, as stated",
                           eps=problem.eps2, delta=0.0, slack=0.0, as_stated=True)
    why = _homogeneous_box(problem)
    if why is None and not homogeneous_scale > 0.0:
        why = "the closed loop is not positively homogeneous around 0"
    if why is None and (eps1_proven is None or not eps1_proven > 0.0):
        why = "positivity with eps1 > 0 was not proven in this run"
    if why is None:
        assert eps1_proven is not None
        on_faces = max(eps1_proven * smallest_nonzero_bound(problem), boundary_min_v or 0.0)
        floor = homogeneous_scale * on_faces  # V >= floor off the hole
        floor = math.nextafter(floor, -math.inf)
        delta = div_up(slack, floor) if floor > 0.0 else math.inf
        if math.isfinite(delta):
            eps = sub_down(problem.eps2, delta)
            return ProvenClaim(
                statement=(f"V(f(x)) <= (1 - {eps:.6g}) V(x) on the region (eps2 {problem.eps2:.6g} lowered by "
                           f"{delta:.3g}: the solver's bound {slack:.3g} over min V >= {floor:.3g} off the "
                           f"homogeneous hole {homogeneous_scale:.4g} * region)"),
                eps=eps, delta=delta, slack=slack, as_stated=False, hole_scale=homogeneous_scale,
            )
        why = "the lower bound of V off the hole underflows"
    return ProvenClaim(
        statement=f"V(f(x)) <= (1 - {problem.eps2:.6g}) V(x) + {slack:.3g} on the region (additive only: {why})",
        slack=slack, as_stated=False,
    )
