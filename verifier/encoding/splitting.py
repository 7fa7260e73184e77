"""Sound reductions of a condition on a box to sub-boxes (faces, slabs) by positive homogeneity.

If ``L(t x) = t L(x)`` for ``t >= 0`` on a box ``H`` that contains the origin, then ``max_H L <= 0``
follows from ``max L <= 0`` on the boundary of H (every x in H is ``t y`` with y on the boundary,
``0 <= t <= 1``), and the worst violation on H, when positive, is attained on its boundary.

* positivity, ``eps1 ||x||_1 - V(x)``: homogeneous on all of R^n when V has no biases.
* decrease, ``V(f(x)) - (1 - eps2) V(x)``: homogeneous on H when V has no biases and the controller is
  positively homogeneous on H.  That holds when pi(0) = 0 exactly, the clamp is inactive on H, and every
  hidden neuron either has pre-activation exactly 0 at x = 0 or keeps its sign on H (by induction each
  neuron is then ``h(x) + y(0)`` with h homogeneous).  We check these premises with sound bounds on
  ``H = s * region`` and take the largest ``s`` that passes (bisection).

With ``s = 1`` the region reduces to its faces; with ``s < 1`` to the slabs ``{x in region : x_k >=
s u_k}`` and ``{x_k <= s l_k}``, which cover the region outside the interior of H (the hole) and H's
boundary.  Faces or slabs where the bound is 0 are dropped (they are not needed to reach every point).

**Clamp pieces** (``clamp_plan``), where the clamp is active on the region and the controller reads each
copy's input through one scalar ``zeta_j = w . x_j`` (``verifier.encoding.univariate``, bias-free): the clamp is
inactive exactly for ``zeta_j`` in an interval ``I = [zeta_minus, zeta_plus]`` containing 0, so the set
``P = {x in region : zeta_j(x) in I for every copy j}`` is convex, contains 0, and the closed loop is
positively homogeneous on it.  The region is covered by

* the faces of the region (non-zero bounds) intersected with P (every copy unclamped), and
* for each copy j and side, ``{x in region : zeta_i in I for i < j, zeta_j >= zeta_plus}`` (resp.
  ``<= zeta_minus``), the other copies free: a point with some copy clamped lies in the piece of the
  first such copy.

A point x != 0 of P is ``t y`` with ``t <= 1`` and y where the ray leaves P: on a face of the region inside
P, or at ``zeta_j(y) = zeta_plus`` or ``zeta_minus`` for some j (a saturated piece's boundary, which that
piece contains).  So ``L <= tol`` on the pieces gives ``L(x) = t L(y) <= tol`` on P, and ``L <= tol`` on
the whole region.  Each piece's controller copies are affine or have one binary, and no piece contains
the origin's neighbourhood, where the whole box's branch and bound cannot prune.  Pieces whose scalar
range misses the box are dropped (they are empty).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from verifier.compiled.problem import Problem
from verifier.encoding.milp import MilpBuilder
from verifier.encoding.network import Encoder
from verifier.encoding.operators import Affine, LeakyReLU
from verifier.encoding.univariate import unclamped_range, univariate_form
from verifier.options import BoundsMethod, Condition

BISECTION_STEPS = 12
# Below this hole scale the slabs cost more than the whole box (measured: r = 0.003 took 7x longer).
MIN_USEFUL_SCALE = 0.25


@dataclass(frozen=True)
class SplitPlan:
    """Boxes to solve, ``(lower, upper)`` pairs, and why they cover the condition on the region.

    ``zeta`` (kind ``clamp``): per box, the range of every controller copy's scalar on that piece, shape
    ``(copies, 2)`` (see ``clamp_plan``); None: the boxes alone."""

    boxes: list[tuple[np.ndarray, np.ndarray]]
    kind: str  # "whole", "faces", "slabs" or "clamp"
    scale: float  # s: the homogeneous hole is s * region (0: none)
    reason: str
    zeta: list[np.ndarray] | None = None


def contains_origin(lower: np.ndarray, upper: np.ndarray) -> bool:
    """Whether the closed box ``[lower, upper]`` contains 0 (on a face counts: enough for homogeneity)."""
    return bool(np.all(lower <= 0.0) and np.all(upper >= 0.0))


def origin_off_interior(lower: np.ndarray, upper: np.ndarray) -> str | None:
    """None where the origin lies strictly inside the box (every ``lower < 0 < upper``), else why no sublevel
    set of V is known to lie in it (the first face through the origin, 1-based coordinates).  The box claim's
    region needs the interior (``verifier.claims.stage``, rule 4); ``contains_origin`` is enough elsewhere."""
    lower, upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    outside = np.flatnonzero((lower > 0.0) | (upper < 0.0))
    if outside.size:
        j = int(outside[0])
        return (f"the origin lies outside the box (x_{j + 1} in [{lower[j]:.6g}, {upper[j]:.6g}]): no region of "
                "attraction")
    face = np.flatnonzero((lower == 0.0) | (upper == 0.0))
    if face.size:
        return (f"the origin lies on the box's face x_{int(face[0]) + 1} = 0: no sublevel set of V is known to lie "
                "in the box")
    return None


def slab_boxes(lower: np.ndarray, upper: np.ndarray, s: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """The 2n slabs of the region outside ``s * region`` (faces when s = 1), skipping zero bounds."""
    boxes = []
    for k in range(lower.shape[0]):
        for bound, is_upper in ((upper[k], True), (lower[k], False)):
            if bound == 0.0:
                continue
            lo, hi = lower.copy(), upper.copy()
            if is_upper:
                lo[k] = s * bound
            else:
                hi[k] = s * bound
            boxes.append((lo, hi))
    return boxes


def split_box(problem: Problem, lower: np.ndarray, upper: np.ndarray
              ) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """Halve a box along its most influential free coordinate: width times the l1 norm of the first-layer
    weights that read it (V's and every controller copy's)."""
    k = int(np.argmax((upper - lower) * problem.input_weight()))
    mid = 0.5 * (lower[k] + upper[k])
    left_upper, right_lower = upper.copy(), lower.copy()
    left_upper[k], right_lower[k] = mid, mid
    return (lower, left_upper), (right_lower, upper)


def controller_homogeneous_on(problem: Problem, s: float, method: BoundsMethod, deadline: float | None = None) -> bool:
    """Whether the premises of homogeneity hold for every controller copy on ``s * region``."""
    net = problem.controller
    layers, negative_slope = list(net.layers), net.negative_slope
    lower, upper = problem.lower, problem.upper
    seen: set[bytes] = set()
    for idx in problem.inputs:
        lo, hi = s * lower[idx], s * upper[idx]
        key = np.concatenate([lo, hi]).tobytes()
        if key in seen:
            continue
        seen.add(key)
        builder = MilpBuilder()
        enc = Encoder(builder, method, deadline=deadline)
        x = builder.add_vars(lo, hi)
        enc.network(layers, negative_slope, x, lo, hi, "controller")
        # pre-activations at x = 0, layer by layer, in float64
        z0 = []
        y = np.zeros((1, len(idx)))
        for W, b in layers:
            z = Affine(W, b).forward(y)
            z0.append(z[0])
            y = LeakyReLU(negative_slope).forward(z)
        for k, (_, zlo, zhi) in enumerate(enc.stats.layer_bounds[:-1]):
            keeps_sign = np.where(z0[k] > 0, zlo >= 0.0, np.where(z0[k] < 0, zhi <= 0.0, True))
            if not np.all(keeps_sign):
                return False
        if net.clamp is not None:
            _, rlo, rhi = enc.stats.layer_bounds[-1]
            if np.any(rlo < net.clamp.lower) or np.any(rhi > net.clamp.upper):
                return False
    return True


def homogeneous_scale(problem: Problem, method: BoundsMethod, deadline: float | None = None) -> float:
    """The largest s in (0, 1] (to 2^-12) with the controller homogeneous on ``s * region``; 0 if none.
    Past ``deadline`` the bisection stops at the largest scale proven so far (still sound)."""
    origin = np.zeros(problem.controller.in_features)
    if problem.controller.raw(origin).any() or problem.controller(origin).any():
        return 0.0
    if controller_homogeneous_on(problem, 1.0, method, deadline):
        return 1.0
    lo, hi = 0.0, 1.0
    for _ in range(BISECTION_STEPS):
        mid = 0.5 * (lo + hi)
        if deadline is not None and time.perf_counter() >= deadline:
            break
        if controller_homogeneous_on(problem, mid, method, deadline):
            lo = mid
        else:
            hi = mid
    return lo


def zeta_range(w: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> tuple[float, float]:
    """The exact range of ``w . x`` over the box ``[lower, upper]``."""
    pos, neg = np.maximum(w, 0.0), np.minimum(w, 0.0)
    return float(pos @ lower + neg @ upper), float(pos @ upper + neg @ lower)


def clamp_plan(problem: Problem, s: float) -> SplitPlan | None:
    """The clamp pieces (module doc) for the decrease, or None where they do not apply (the controller does
    not read one scalar per copy, has no clamp, or its clamp excludes 0).  ``s``: the homogeneous hole's
    scale, kept for the claim (``verifier.claims.proven``), which needs ``L <= tol`` off the hole: this plan
    proves it on the whole region."""
    net = problem.controller
    form = univariate_form(net.layers, net.negative_slope, net.clamp)
    if form is None or net.clamp is None:
        return None
    try:
        minus, plus = unclamped_range(form)
    except ValueError:
        return None
    lower, upper = problem.lower, problem.upper
    copies = len(problem.inputs)
    inside = np.array([minus, plus])
    free = np.array([-np.inf, np.inf])

    def ranges(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        return np.array([zeta_range(form.w, lo[idx], hi[idx]) for idx in problem.inputs])

    def meets(r: np.ndarray, want: np.ndarray) -> bool:
        return bool(np.all(np.maximum(r[:, 0], want[:, 0]) <= np.minimum(r[:, 1], want[:, 1])))

    boxes: list[tuple[np.ndarray, np.ndarray]] = []
    zetas: list[np.ndarray] = []
    all_inside = np.tile(inside, (copies, 1))
    for lo, hi in slab_boxes(lower, upper, 1.0):
        if meets(ranges(lo, hi), all_inside):
            boxes.append((lo, hi))
            zetas.append(all_inside)
    region_ranges = ranges(lower, upper)
    faces = len(boxes)
    for j in range(copies):
        for side in (np.array([plus, np.inf]), np.array([-np.inf, minus])):
            if not np.isfinite(side).any():
                continue
            z = np.tile(free, (copies, 1))
            z[:j] = inside
            z[j] = side
            if meets(region_ranges, z):
                boxes.append((lower, upper))
                zetas.append(z)
    if len(boxes) == faces:
        return None  # the clamp is inactive on the region: the faces plan applies
    return SplitPlan(boxes, "clamp", s, (
        f"clamp active: {faces} faces with every controller copy unclamped (homogeneous there) and "
        f"{len(boxes) - faces} pieces where a copy is clamped (scalar input range [{minus:.4g}, {plus:.4g}] "
        f"unclamped)"), zetas)


def plan_split(problem: Problem, condition: Condition, method: BoundsMethod, enabled: bool,
               deadline: float | None = None) -> SplitPlan:
    """Choose the sub-boxes for ``condition``: faces, clamp pieces, slabs around a homogeneous hole, or the
    whole box."""
    lower, upper = problem.lower, problem.upper
    whole = [(lower, upper)]
    if not enabled:
        return SplitPlan(whole, "whole", 0.0, "splitting disabled")
    if problem.lyapunov.has_bias:
        return SplitPlan(whole, "whole", 0.0, "V has biases: not positively homogeneous")
    if not contains_origin(lower, upper):
        return SplitPlan(whole, "whole", 0.0, "the region does not contain the origin")
    if condition == "positivity":
        return SplitPlan(slab_boxes(lower, upper, 1.0), "faces", 1.0, "V has no biases: homogeneous")
    s = homogeneous_scale(problem, method, deadline)
    if s >= 1.0:
        return SplitPlan(slab_boxes(lower, upper, 1.0), "faces", 1.0,
                         "closed loop positively homogeneous on the whole region")
    pieces = clamp_plan(problem, s)
    if pieces is not None:
        return pieces
    if s >= MIN_USEFUL_SCALE:
        return SplitPlan(slab_boxes(lower, upper, s), "slabs", s,
                         f"closed loop positively homogeneous on the hole {s:.4g} * region")
    return SplitPlan(whole, "whole", s, f"homogeneous hole too small to pay (scale {s:.3g})")
