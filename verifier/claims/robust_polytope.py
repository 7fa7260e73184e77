"""The joint-polytope robust claim (issue 30): one coupled polytope P over the whole state, invariant whatever
the leader does.

A platoon certificate with ``robust_set: {kind: polytope, facets, offsets}`` (``verifier.model.joint_polytope``)
declares ``P = {x in R^2N : C x <= b}``, ``x = (e_p1, e_v1, ..., e_pN, e_vN)``, and claims, for every x in P and
every leader acceleration ``|a_0| <= a_max`` (``system.leader_accel_max``), under the product set's condition names
(``verifier.claims.robust_set``):

* ``robust_set_in_box``: P lies in the region box: the certified LP extents of every coordinate
  (``verifier.compiled.joint_set``) lie ``GEOMETRY_TOL`` of the box's half-width inside;
* ``robust_set_invariance``: for every facet j, ``max c_j . f(x, a_0) <= b_j`` over x in P and ``|a_0| <= a_max``,
  ``f`` the closed loop ``x_1' = A x_1 + B (a_0 - u_1)``, ``x_i' = A x_i + B (u_(i-1) - u_i)``, ``u_i = pi(x_i)``
  the clamped controller, ``A = [[1, dt], [0, 1]]``, ``B = (0, dt)``: one MILP per facet over P with N controller
  copies and a_0 a bounded variable (``verifier.claims.robust_polytope_proof``).

A trajectory that starts in P stays in P and in the box under every leader with ``|a_0(k)| <= a_max``; the box
claim (the nominal decrease on the whole box) makes it converge while the leader cruises.

**Tolerances** as the product set's: each MILP in units ``x = s y`` (s a power of two at least P's largest
|coordinate|), HiGHS's bound widened by its resolution, ``verified`` needs ``bound_j <= b_j - tolerance s |c_j|``.
**Counterexamples** are a state strictly inside P and an a_0 where ``f(x, a_0)`` leaves P (or x the box),
re-evaluated in float64; the claim stage keeps them only beyond their rounding bound (``margin``,
``verifier.claims.robust_set.robust_set_beyond_roundoff``).  They are searched first among the LPs' vertices,
hit-and-run samples of P and 0 (a_0 at +-a_max), then among the MILPs' own points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from verifier.claims.robust_set import (
    ROBUST_SET_IN_BOX,
    ROBUST_SET_INVARIANCE,
    DisturbedLoop,
    in_box_result,
    pow2_at_least,
)
from verifier.compiled.joint_set import JointSet
from verifier.compiled.roundoff import UNIT_ROUNDOFF
from verifier.model.certificate import Certificate
from verifier.model.joint_polytope import JointPolytope
from verifier.options import VerifyOptions
from verifier.results import ConditionResult, RobustSetGuarantee

SAMPLES = 512
"""Hit-and-run points of P in the attack."""


@dataclass(frozen=True)
class PolytopeCheck(DisturbedLoop):
    """What the claim needs: the set, the clamped controller, dt [s], a_max [m/s^2] and the region (2N,)."""

    set: JointSet

    @classmethod
    def from_certificate(cls, cert: Certificate) -> PolytopeCheck | None:
        """None where the certificate declares no joint polytope."""
        if not isinstance(cert.robust_set, JointPolytope):
            return None
        return cls.of_platoon(cert, set=JointSet.from_model(cert.robust_set))

    @property
    def vehicles(self) -> int:
        return self.set.vehicles

    @property
    def scale(self) -> float:
        """P's power-of-two scale s: at least its largest |coordinate| (certified extents)."""
        return pow2_at_least(float(np.max(np.maximum(-self.set.lo, self.set.hi))))

    def slack(self, Y: np.ndarray) -> np.ndarray:
        """``max_j c_j . y - b_j`` at rows of Y (batch, 2N): (batch,)."""
        return self.set.slack(Y)

    def inside(self, X: np.ndarray) -> np.ndarray:
        """Rows of X (batch, 2N) strictly inside P beyond the membership test's rounding: (batch,) bool."""
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        mag = np.abs(X) @ np.abs(self.set.C).T + self.set.b
        slack = X @ self.set.C.T - self.set.b + (X.shape[1] + 4) * UNIT_ROUNDOFF * mag
        return np.all(slack < 0.0, axis=1)

    def margin(self, condition: str, x: np.ndarray, a0: float) -> float:
        """The rounding bound of ``violation`` at one (x, a_0) (``verifier.compiled.roundoff``'s style)."""
        if condition == ROBUST_SET_IN_BOX:
            return 0.0  # a comparison of the state itself: exact
        nxt = self.abs_successor(x, a0).reshape(-1)
        return self.rounding_bound(float((np.abs(self.set.C) @ nxt + self.set.b).max()), nxt.size)

    def worst(self, X: np.ndarray) -> tuple[np.ndarray, float, float]:
        """Among rows of X (k, 2N) strictly inside P and a_0 = +-a_max (the facets are linear in a_0): ``(x, a_0,
        float64 violation)`` of the largest invariance violation (0 and a_0 = 0 where no row is inside)."""
        X = np.atleast_2d(X)
        X = np.vstack([X[self.inside(X)], np.zeros((1, X.shape[1]))])
        best = (X[-1], 0.0, -np.inf)
        for a in (self.a_max, -self.a_max):
            v = self.violation(ROBUST_SET_INVARIANCE, X, np.full(X.shape[0], a))
            k = int(np.argmax(v))
            if v[k] > best[2]:
                best = (X[k], float(a), float(v[k]))
        return best

    def attack_points(self, seed: int = 0) -> np.ndarray:
        """The attack's points of P (module doc): the LPs' vertices and ``SAMPLES`` hit-and-run points, (k, 2N)."""
        return np.vstack([self.set.points, self.set.samples(SAMPLES, seed)])


def polytope_in_box(check: PolytopeCheck, options: VerifyOptions, started: float) -> ConditionResult:
    """``robust_set_in_box`` (module doc): exact by the certified extents; a violation at an LP vertex of P."""
    half = np.maximum(-check.lower, check.upper)
    over = np.maximum(check.set.hi - check.upper, check.lower - check.set.lo) / half  # (2N,)
    return in_box_result(over, options, started, check.vehicles, "every coordinate's certified LP extent over P",
                         f"P's extent along x[{int(np.argmax(over))}]", lambda: _vertex_outside(check))


def _vertex_outside(check: PolytopeCheck) -> tuple[np.ndarray, float, str] | None:
    """The LP vertex of P strictly inside it farthest outside the box (float64): ``(x, excess, message)``, or
    None where none is outside."""
    X = check.set.points[check.inside(check.set.points)]
    if not X.shape[0]:
        return None
    value = check.violation(ROBUST_SET_IN_BOX, X, np.zeros(X.shape[0]))
    i = int(np.argmax(value))
    if not value[i] > 0.0:
        return None
    return X[i], float(value[i]), (f"P reaches {float(value[i]):.4g} beyond the box (a vertex of P from its "
                                   "coordinate LPs, float64)")


def polytope_summary(check: PolytopeCheck, verified: bool, headway: float | None) -> RobustSetGuarantee:
    """What P guarantees in metres: s*, per-vehicle start scales, spacing and speed-error ranges (certified LP
    extents, outwards), the minimum gap ``headway + min spacing error over P``."""
    lo, hi = check.set.lo.reshape(-1, 2), check.set.hi.reshape(-1, 2)
    gap = None if headway is None or not verified else math.nextafter(float(headway + lo[:, 0].min()), -math.inf)
    return RobustSetGuarantee(
        kind="polytope", facets=int(check.set.C.shape[0]), proven=verified,
        start_scale=check.set.start_scale(check.lower, check.upper),
        vehicle_start_scales=[check.set.start_scale(check.lower, check.upper, i) for i in range(check.vehicles)],
        spacing_min_m=[float(v) for v in lo[:, 0]], spacing_max_m=[float(v) for v in hi[:, 0]],
        speed_error_min_mps=[float(v) for v in lo[:, 1]], speed_error_max_mps=[float(v) for v in hi[:, 1]],
        min_gap_m=gap,
    )
