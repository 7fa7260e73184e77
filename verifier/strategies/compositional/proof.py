"""What the parts of a compositional proof prove, with their tolerances (issue 19; docs/verifier.md).

``verifier.strategies.compositional.milps`` solves the pair, supply and positivity MILPs; this module decides how
precisely
each must be proven and turns their proven bounds into the claim, stated the way ``verifier.claims.proven``
states a monolithic one: as stated, with a soundly lowered eps, or (only where no rate can be derived)
with an additive slack.  Every tolerance comes from the claim and V (c_i W on the boxes), never from h.

**Positivity as a rate.**  Part j proves ``(eps1 / c) ||z||_1 - W(z) <= b_j`` on its box B (c the smallest
weight of its vehicles).  W is bias-free, so positively homogeneous, and ``||z||_1 >= r`` on the faces of
B at non-zero bounds (r: B's smallest non-zero |bound|), so ``W(z) >= (eps1 / c - b_j / r) ||z||_1`` on B,
and for each of its vehicles i ``c_i W(z) >= (eps1 - delta_i) ||z||_1`` with ``delta_i = eps1 (1 - c_i /
c) + c_i b_j / r`` (at most ``c b_j / r`` while b_j is small); summing: ``V(x) >= (eps1 - max_i delta_i)
||x||_1``.

**The decrease as a rate.**  Let ``m_i > 0`` be a proven lower bound of W on the faces of B_i at non-zero
bounds (``face_floors``) and the closed loop positively homogeneous on ``s * region`` (every controller
copy, ``verifier.encoding.splitting.homogeneous_scale``).  Pair i's value ``P_i(y, z) = g_i(y, z) - h(y) + Q_i h(z)``
is proven ``<= b_i`` on ``B_{i-1} x B_i``.  Off the hole ``s B_{i-1} x s B_i`` either W(z) >= s m_i or
W(y) >= s m_{i-1}, so ``P_i <= dz_i W(z) + dy_i W(y)`` there, with ``dz_i = b_i / (s m_i)`` and ``dy_i =
b_i / (s m_{i-1})``; inside the hole the same holds by homogeneity (P_i, W are positively homogeneous there).
The supply part proves ``-h <= b'_i``, so ``-h(z) <= ds_i W(z)`` with ``ds_i = b'_i / (s m_i)``.  Summing
``c_i g_i`` as in the theorem of ``verifier.strategies.compositional.milps`` (``c_i Q_i >= c_{i+1}``):

    V(f(x)) - (1 - eps2) V(x) <= sum_i c_i W(x_i) (dz_i + Q_i ds_i + q_i dy_{i+1}) <= Delta V(x),

``Delta = max_i (dz_i + Q_i ds_i + q_i dy_{i+1})``: the decrease holds with ``eps2 - Delta`` on the whole
region, whatever the spread of the c_i.  The parts' tolerances are chosen so that Delta (and the
positivity's delta) stays within half of ``max_eps_loss`` of the stated eps: ``theta s min(m_{i-1}, m_i)``
for a pair and ``theta s m_i`` for a supply, ``theta = max_eps_loss eps2 / (2 (1 + Q_max + q_max))``;
``max_eps_loss eps1 r / (2 c)`` for a positivity part.  A part whose tolerance falls below HiGHS's
resolution (``verifier.claims.proven.MIN_TOLERANCE`` in its own units) cannot be proven: it is ``unknown``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from verifier.claims.proven import div_up, sub_down
from verifier.compiled.separable_parts import Part, group_decays
from verifier.compiled.separable_problem import SeparableProblem
from verifier.options import VerifyOptions
from verifier.results import PartResult, ProvenClaim


@dataclass(frozen=True)
class Floors:
    """What the rates rest on: ``m`` (per vehicle, shape (N,)): a proven lower bound of W on the faces of
    its box at non-zero bounds (nan where unknown); ``hole``: s, the closed loop is positively homogeneous
    on ``s * region`` (0: nowhere)."""

    m: np.ndarray
    hole: float

    @property
    def rate_possible(self) -> bool:
        return bool(self.hole > 0.0 and np.all(np.isfinite(self.m)) and np.all(self.m > 0.0))


def smallest_nonzero(lo: np.ndarray, hi: np.ndarray) -> float:
    """A box's smallest non-zero |bound| (0 if every bound is 0)."""
    b = np.abs(np.concatenate([lo, hi]))
    b = b[b > 0.0]
    return float(b.min()) if b.size else 0.0


@dataclass(frozen=True)
class Tolerances:
    """Per part (by its index in the plan), the tolerance in W's units its proven bound must meet, and
    why (for the message); ``mode``: ``rate`` (the claim is derived as a rate) or ``additive``."""

    values: tuple[float, ...]
    mode: str
    reason: str


def tolerances(problem: SeparableProblem, parts: list[Part], options: VerifyOptions, floors: Floors | None
               ) -> Tolerances:
    """The tolerance of every part (module doc).  ``options.claim.tolerance * problem.v_scale`` (V's scale)
    is the claim's additive tolerance, split over the parts as the summed theorem needs."""
    c = problem.weights
    loss = options.claim.max_eps_loss
    s1 = float(c.sum())
    Q = group_decays(parts, problem.vehicles)
    s2 = float(c @ Q)
    additive = options.claim.tolerance * problem.v_scale
    t_abs = {"pair": additive / (2.0 * s1), "supply": additive / (2.0 * s2) if s2 > 0 else additive / s1,
             "positivity": additive / s1}
    rate = floors is not None and floors.rate_possible and problem.eps2 > 0.0
    theta = 0.0
    if rate:
        assert floors is not None
        q = problem.decay_ratios
        theta = 0.5 * loss * problem.eps2 / (1.0 + float(Q.max()) + float(q.max()))
    out = []
    for part in parts:
        idx = np.asarray(part.vehicles) - 1
        t = t_abs[part.kind]
        if part.kind == "positivity":
            r = smallest_nonzero(*part.box)
            if r > 0.0:
                t = min(t, 0.5 * loss * problem.eps1 * r / float(c[idx].min()))
        elif rate:
            assert floors is not None
            m = floors.m
            if part.kind == "pair":
                prev = np.where(idx > 0, m[np.maximum(idx - 1, 0)], np.inf)
                floor = float(np.minimum(m[idx], prev).min())
            else:
                floor = float(m[idx].min())
            t = min(t, theta * floors.hole * floor)
        out.append(t)
    if rate:
        assert floors is not None
        reason = f"rate: homogeneous hole {floors.hole:.4g} * region, W >= {float(floors.m.min()):.3g} on the faces"
    elif floors is None:
        reason = "additive: no floor of W computed"
    elif not floors.hole > 0.0:
        reason = "additive: the closed loop is not positively homogeneous around 0"
    elif not problem.eps2 > 0.0:
        reason = "additive: eps2 is 0"
    else:
        reason = "additive: W is not proven positive on every box's faces"
    return Tolerances(tuple(out), "rate" if rate else "additive", reason)


def claim_bound(problem: SeparableProblem, parts: list[Part], results: list[PartResult]) -> float | None:
    """The proven bound on the claim's violation (V units) that the parts' bounds give (the theorem of
    ``verifier.strategies.compositional.milps``)."""
    c = problem.weights
    Q = group_decays(parts, c.shape[0])
    total = 0.0
    for p, r in zip(parts, results, strict=True):
        if r.upper_bound is None:
            return None
        idx = np.asarray(p.vehicles) - 1
        weight = float((c[idx] * Q[idx]).sum()) if p.kind == "supply" else float(c[idx].sum())
        total += max(r.upper_bound, 0.0) * weight
    return total


def _bound(res: PartResult) -> float:
    return max(float(res.upper_bound), 0.0) if res.upper_bound is not None else math.inf


def positivity_rate(problem: SeparableProblem, parts: list[Part], results: list[PartResult]) -> ProvenClaim:
    """The positivity claim the proven positivity parts give (module doc)."""
    c = problem.weights
    delta, additive = 0.0, 0.0
    for part, res in zip(parts, results, strict=True):
        b = _bound(res)
        idx = np.asarray(part.vehicles) - 1
        additive += b * float(c[idx].sum())
        if b == 0.0:
            continue
        r = smallest_nonzero(*part.box)
        if not r > 0.0:
            delta = math.inf
            continue
        # vehicle j of the part: c_j W >= (eps1 c_j / c_min - c_j b / r) ||z||_1 (the part's scale is
        # eps1 / c_min), so its loss is eps1 (1 - c_j / c_min) + c_j b / r, largest at c_j = c_min when b
        # is small; evaluated for every j, rounded up
        cj, c_min = c[idx], float(c[idx].min())
        loss_j = problem.eps1 * (1.0 - cj / c_min) + cj * b / r
        delta = max(delta, math.nextafter(float(max(loss_j.max(), 0.0)) * (1.0 + 4e-16), math.inf))
    eps1 = problem.eps1
    if delta == 0.0:
        return ProvenClaim(statement=f"V(x) >= {eps1:.6g} ||x||_1 on the region, as stated",
                           eps=eps1, delta=0.0, slack=0.0, as_stated=True)
    if math.isfinite(delta):
        eps = sub_down(eps1, delta)
        return ProvenClaim(
            statement=(f"V(x) >= {eps:.6g} ||x||_1 on the region (eps1 {eps1:.6g} lowered by {delta:.3g}: each "
                       "positivity part's bound over its box's smallest non-zero |bound|, times its weight)"),
            eps=eps, delta=delta, slack=additive, as_stated=False)
    return ProvenClaim(statement=f"V(x) >= {eps1:.6g} ||x||_1 - {additive:.3g} on the region (additive only: a "
                                 "box is the origin)", slack=additive, as_stated=False)


def decrease_rate(problem: SeparableProblem, parts: list[Part], results: list[PartResult], floors: Floors | None,
                  additive_bound: float) -> ProvenClaim:
    """The decrease claim the proven pair and supply parts give (module doc); ``additive_bound``: the summed
    bound in V's units (the statement when no rate can be derived)."""
    N = problem.vehicles
    eps2 = problem.eps2
    b_pair, b_sup = np.zeros(N), np.zeros(N)
    for part, res in zip(parts, results, strict=True):
        idx = np.asarray(part.vehicles) - 1
        (b_pair if part.kind == "pair" else b_sup)[idx] = _bound(res)
    if not (b_pair.any() or b_sup.any()):
        return ProvenClaim(statement=f"V(f(x)) <= (1 - {eps2:.6g}) V(x) on the region, as stated",
                           eps=eps2, delta=0.0, slack=0.0, as_stated=True)
    if floors is not None and floors.rate_possible:
        s, m = floors.hole, floors.m
        Q = group_decays(parts, N)
        q = problem.decay_ratios
        floor = np.array([math.nextafter(s * float(v), -math.inf) for v in m])
        dz = np.array([div_up(b, f) for b, f in zip(b_pair, floor, strict=True)])
        ds = np.array([div_up(b, f) for b, f in zip(b_sup, floor, strict=True)])
        dy_next = np.array([div_up(float(b_pair[i + 1]), float(floor[i])) if i + 1 < N else 0.0 for i in range(N)])
        terms = dz + Q * ds + q * dy_next
        delta = math.nextafter(float(terms.max()), math.inf)
        if math.isfinite(delta):
            eps = sub_down(eps2, delta)
            return ProvenClaim(
                statement=(f"V(f(x)) <= (1 - {eps:.6g}) V(x) on the region (eps2 {eps2:.6g} lowered by {delta:.3g}: "
                           f"each pair's bound over W >= {float(floor.min()):.3g} off the homogeneous hole {s:.4g} "
                           "* region, summed over the platoon)"),
                eps=eps, delta=delta, slack=additive_bound, as_stated=False, hole_scale=s)
    return ProvenClaim(
        statement=(f"V(f(x)) <= (1 - {eps2:.6g}) V(x) + {additive_bound:.3g} on the region (additive only: the "
                   "closed loop is not positively homogeneous around 0, or W's floor on a box is not positive)"),
        slack=additive_bound, as_stated=False)
