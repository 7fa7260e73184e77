"""The product-set robust claim (issue 30): one polygon per vehicle, invariant whatever the leader does.

A platoon certificate with ``robust_set`` (``verifier.model.vehicle_polytopes``) declares
``P = {x : c_j . x_i <= b_ij for every vehicle i and facet j}`` and claims, for every x in P and every
leader acceleration ``|a_0| <= a_max`` (``system.leader_accel_max``):

* ``robust_set_in_box``: P lies in the region box (each P_i in vehicle i's box; exact at P_i's vertices,
  ``verifier.compiled.polygons``);
* ``robust_set_invariance``: ``f(x, a_0)`` lies in P, i.e. for every i and j, ``c_j . x_i' <= b_ij`` with
  ``x_i' = A x_i + B (u_(i-1) - pi(x_i))``, ``A = [[1, dt], [0, 1]]``, ``B = (0, dt)``, ``u_0 = a_0`` and
  ``u_(i-1) = pi(x_(i-1))`` (the clamped controller).

Together a trajectory that starts in P stays in P (and in the box) under every leader with ``|a_0(k)| <=
a_max``; the certificate's box claim (the nominal decrease on the whole box) makes it converge while the
leader cruises.  Because P is a product and ``x_i'`` depends on ``x_(i-1)`` only through ``u_(i-1)``,

    max_{x in P} c_j . x_i' = max_{z in P_i} [c_j . A z - (c_j . B) pi(z)] + max_{u in U_(i-1)} (c_j . B) u,

with ``U_0 = [-a_max, a_max]`` and ``U_(i-1) = [min, max]`` of pi over P_(i-1): per vehicle one small MILP per
facet (2 variables and the controller) and two for pi's range, whatever N is.

**Tolerances.**  Each MILP is solved in units ``z = s y`` (s a power of two at least P_i's half-extent, so y
is about 1 and the controller's first layer is scaled exactly); HiGHS's bound is widened by its resolution
(``verifier.claims.proven.resolution``) and mapped back.  ``verified`` needs every
``bound_ij <= b_ij - tolerance s |c_j|`` (``options.claim.tolerance``, 1e-6 by default, of P_i's scale) and
every vertex ``GEOMETRY_TOL`` of the box's half-width inside the box.  **Counterexamples** are a state x
strictly inside P (float64: ``C x_i < b_i`` for every i) and a leader acceleration a_0 where ``f(x, a_0)``
leaves P (or x leaves the box), re-evaluated in float64; the claim stage keeps them only beyond their
rounding bound (``margin``).  They are searched first (vertices, edge points and seeded samples of every
P_i; a_0 at +-a_max), then among the MILPs' own points.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, Self

import numpy as np

from verifier.compiled.polygons import VehicleSets
from verifier.compiled.problem import CompiledNetwork
from verifier.compiled.roundoff import SAFETY, UNIT_ROUNDOFF, abs_forward
from verifier.model.certificate import Certificate, PlatoonSystem
from verifier.options import VerifyOptions
from verifier.results import ConditionResult, Status

ROBUST_SET_INVARIANCE = "robust_set_invariance"
ROBUST_SET_IN_BOX = "robust_set_in_box"
ROBUST_SET_CONDITIONS = (ROBUST_SET_INVARIANCE, ROBUST_SET_IN_BOX)
GEOMETRY_TOL = 1e-9
"""How far inside the box every vertex must be, relative to the box's half-width (vertex rounding)."""
SHRINK = 1.0 - 2.0 ** -30
"""Candidate points are pulled this far towards 0, strictly inside P (every offset > 0)."""
EDGE_POINTS = 8
SAMPLES = 256


def disturbed_successor(controller: CompiledNetwork, dt: float, vehicles: int, X: np.ndarray, a0: np.ndarray
                        ) -> np.ndarray:
    """The platoon's closed loop under the leader's acceleration, ``f(x, a_0)``, at rows of X (batch, 2N) and
    a0 (batch,) [m/s^2]: (batch, 2N); vehicle 1's predecessor command is a_0 (both robust-set kinds)."""
    Z = np.atleast_2d(np.asarray(X, dtype=np.float64)).reshape(-1, vehicles, 2)
    u = controller(Z.reshape(-1, 2))[:, 0].reshape(Z.shape[0], vehicles)
    prev = np.concatenate([np.asarray(a0, dtype=np.float64).reshape(-1, 1), u[:, :-1]], axis=1)
    out = np.stack([Z[:, :, 0] + dt * Z[:, :, 1], Z[:, :, 1] + dt * (prev - u)], axis=2)
    return out.reshape(Z.shape[0], -1)


def box_excess(X: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """``max_k max(x_k - upper_k, lower_k - x_k)`` at rows of X (batch, 2N): > 0 outside the box."""
    return np.maximum(X - upper, lower - X).max(axis=1)


@dataclass(frozen=True)
class DisturbedLoop(ABC):
    """The float64 side both robust-set kinds share: the clamped controller, dt [s], a_max [m/s^2] and the
    region (2N,) (a subclass adds its compiled set as its last field), ``vehicles`` and the set's ``slack``
    (rows of successors outside the set: > 0)."""

    controller: CompiledNetwork
    dt: float
    a_max: float
    lower: np.ndarray
    upper: np.ndarray

    @classmethod
    def of_platoon(cls, cert: Certificate, **compiled_set: object) -> Self:
        """``cls`` of the platoon certificate ``cert`` (a_max 0 where it declares none) and ``compiled_set``,
        the subclass's set field by name."""
        assert isinstance(cert.system, PlatoonSystem)
        lower, upper = cert.region.arrays()
        return cls(CompiledNetwork.from_model(cert.controller), float(cert.system.dt),
                   float(cert.system.leader_accel_max or 0.0), lower, upper, **compiled_set)

    @property
    @abstractmethod
    def vehicles(self) -> int:
        """N."""

    @abstractmethod
    def slack(self, Y: np.ndarray) -> np.ndarray:
        """How far rows of Y (batch, 2N) lie outside the set, in its units: (batch,), > 0 outside."""

    def successor(self, X: np.ndarray, a0: np.ndarray) -> np.ndarray:
        """``f(x, a_0)`` at rows of X (batch, 2N), a0 (batch,) [m/s^2]: (batch, 2N)."""
        return disturbed_successor(self.controller, self.dt, self.vehicles, X, a0)

    def violation(self, condition: str, X: np.ndarray, a0: np.ndarray) -> np.ndarray:
        """The set's ``slack`` at ``f(x, a_0)`` (invariance) or ``max_k max(x_k - upper_k, lower_k - x_k)`` (in
        the box) at rows of X (batch, 2N): shape (batch,)."""
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        if condition == ROBUST_SET_IN_BOX:
            return box_excess(X, self.lower, self.upper)
        return self.slack(self.successor(X, a0))

    def abs_successor(self, x: np.ndarray, a0: float) -> np.ndarray:
        """A bound on ``|f(x, a_0)|`` at one state x (2N,): the loop on ``|x|``, ``|pi|``'s bound
        (``abs_forward``) and ``|a_0|``, every term added: (N, 2)."""
        Z = np.abs(np.asarray(x, dtype=np.float64)).reshape(self.vehicles, 2)
        u = abs_forward(self.controller, Z)[:, 0]
        prev = np.concatenate([[abs(a0)], u[:-1]])
        return np.stack([Z[:, 0] + self.dt * Z[:, 1], Z[:, 1] + self.dt * (prev + u)], axis=1)

    def rounding_bound(self, mag: float, terms: int = 0) -> float:
        """``margin``'s rounding bound of a slack of magnitude ``mag`` (``|c_j| . abs_successor + b_j``): the
        controller's depth plus 8, plus ``terms`` (the joint polytope's facets sum over all 2N coordinates)."""
        depth = sum(W.shape[1] + 1 for W, _ in self.controller.layers) + 8 + terms
        nu = depth * UNIT_ROUNDOFF
        return SAFETY * nu / (1.0 - nu) * mag


@dataclass(frozen=True)
class RobustSetCheck(DisturbedLoop):
    """What the claim needs: the sets, the clamped controller, dt [s], a_max [m/s^2] and the region (2N,)."""

    sets: VehicleSets

    @classmethod
    def from_certificate(cls, cert: Certificate) -> RobustSetCheck | None:
        """None where the certificate declares no ``robust_set`` of kind ``vehicle_polytopes``."""
        if cert.robust_set is None or cert.robust_set.kind != "vehicle_polytopes":
            return None
        return cls.of_platoon(cert, sets=VehicleSets.from_model(cert.robust_set))

    @property
    def vehicles(self) -> int:
        return self.sets.vehicles

    def slack(self, Y: np.ndarray) -> np.ndarray:
        """``max_ij c_j . y_i - b_ij`` at rows of Y (batch, 2N): (batch,)."""
        return self.sets.slack(Y)

    def inside(self, X: np.ndarray) -> np.ndarray:
        """Rows of X (batch, 2N) strictly inside P beyond the membership test's rounding: (batch,) bool."""
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        Z = np.abs(X).reshape(X.shape[0], self.vehicles, 2)
        mag = np.einsum("bnk,mk->bnm", Z, np.abs(self.sets.C)) + self.sets.b[None]
        slack = np.einsum("bnk,mk->bnm", X.reshape(Z.shape), self.sets.C) - self.sets.b[None]
        slack = slack + 4 * UNIT_ROUNDOFF * mag
        return np.all(slack < 0.0, axis=(1, 2))

    def margin(self, condition: str, x: np.ndarray, a0: float) -> float:
        """The rounding bound of ``violation`` at one (x, a_0) (``verifier.compiled.roundoff``'s style)."""
        if condition == ROBUST_SET_IN_BOX:
            return 0.0  # a comparison of the state itself: exact
        nxt = self.abs_successor(x, a0)
        return self.rounding_bound(float((nxt @ np.abs(self.sets.C).T + self.sets.b).max()))


def excess_rounded_up(value: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``value - b`` rounded up past the float64 error of the subtraction and of ``value`` itself (8 ulps of
    each): a facet's margin as both robust-set kinds judge it."""
    return (value - b) * (1.0 + 8.0 * 2.0 ** -53) + 8.0 * 2.0 ** -53 * np.abs(b)


def pow2_at_least(v: float) -> float:
    """The smallest power of two >= ``v`` (> 0): P_i's exact scale ``s``."""
    return 2.0 ** math.ceil(math.log2(max(v, 1e-300)))


def in_box_result(over: np.ndarray, options: VerifyOptions, started: float, vehicles: int, what: str, near: str,
                  breach: Callable[[], tuple[np.ndarray, float, str] | None]) -> ConditionResult:
    """``robust_set_in_box`` of either kind from ``over``, the excess of P's extents over the box relative to its
    half-width (any shape; no MILP, the time counted from ``started``): ``verified`` where every entry is at most
    ``-GEOMETRY_TOL`` (``what``: what the message says lies in the box); else ``violated`` where ``breach`` finds
    a float64 point of P outside the box, ``(x (2N,), its excess, the message)`` (a_0 = 0); else ``unknown``
    (``near``: what the message says lies within the tolerance of the box's face)."""
    worst = float(over.max())
    common = dict(mode=options.claim.mode, tolerance=GEOMETRY_TOL, scale=1.0, subproblems=0,
                  solve_time_s=time.perf_counter() - started, bounds=options.encoding.bounds)
    if worst <= -GEOMETRY_TOL:
        return ConditionResult(status=Status.VERIFIED, upper_bound=worst, **common,
                               message=f"{what} lies in the box (closest: {-worst:.3g} of the half-width inside)")
    found = breach()
    if found is not None:
        x, value, message = found
        return ConditionResult(status=Status.VIOLATED, max_violation=value, counterexample=[float(t) for t in x],
                               disturbance=[0.0] * (vehicles + 1), **common, message=message)
    return ConditionResult(status=Status.UNKNOWN, upper_bound=worst, **common,
                           message=f"{near} is within {GEOMETRY_TOL:g} of the box's face (rounding): not proven")


# ---- candidate points (the attack, and the counterexamples) ----------------------------------------------

def candidates(vertices: np.ndarray, seed: int) -> np.ndarray:
    """Points of one polygon: its vertices, ``EDGE_POINTS`` per edge and ``SAMPLES`` seeded convex
    combinations, pulled by ``SHRINK`` towards 0: shape (k, 2)."""
    rng = np.random.default_rng(seed)
    nxt = np.roll(vertices, -1, axis=0)
    t = np.linspace(0.0, 1.0, EDGE_POINTS, endpoint=False)[1:]
    edges = (vertices[:, None, :] * (1.0 - t)[None, :, None] + nxt[:, None, :] * t[None, :, None]).reshape(-1, 2)
    w = rng.dirichlet(np.ones(vertices.shape[0]), size=SAMPLES)
    return np.vstack([vertices, edges, w @ vertices]) * SHRINK


@dataclass
class _VehicleBound:
    """Per vehicle: the proven (or attacked) parts of every facet's bound and the points attaining them."""

    own: np.ndarray            # (m,) max over P_i of c_j . A z - (c_j . B) pi(z)
    own_z: np.ndarray          # (m, 2) where
    u_hi: float                # max of u_(i-1) (a_max for vehicle 1)
    u_lo: float
    u_hi_z: np.ndarray | None  # (2,) the predecessor's state attaining it (None for the leader)
    u_lo_z: np.ndarray | None


def _own_values(check: RobustSetCheck, Z: np.ndarray) -> np.ndarray:
    """``c_j . A z - (c_j . B) pi(z)`` at rows of Z (k, 2): (k, m)."""
    C, dt = check.sets.C, check.dt
    u = check.controller(Z)[:, 0]
    Az = np.stack([Z[:, 0] + dt * Z[:, 1], Z[:, 1]], axis=1)
    return Az @ C.T - np.outer(u, C[:, 1] * dt)


def attack_bounds(check: RobustSetCheck, seed: int = 0) -> list[_VehicleBound]:
    """The attack's per-vehicle values (module doc): float64 maxima over every P_i's candidate points."""
    out: list[_VehicleBound] = []
    sets = check.sets
    pts = [candidates(v, seed + i) for i, v in enumerate(sets.vertices)]
    # strictly inside P_i only (a vertex is P's up to rounding), the origin always among them
    pts = [np.vstack([P[np.all(sets.b[i] > P @ sets.C.T, axis=1)], np.zeros((1, 2))]) for i, P in enumerate(pts)]
    pis = [check.controller(P)[:, 0] for P in pts]
    for i, P in enumerate(pts):
        values = _own_values(check, P)
        k = np.argmax(values, axis=0)
        if i == 0:
            hi, lo, zhi, zlo = check.a_max, -check.a_max, None, None
        else:
            u = pis[i - 1]
            hi, lo = float(u.max()), float(u.min())
            zhi, zlo = pts[i - 1][int(np.argmax(u))], pts[i - 1][int(np.argmin(u))]
        out.append(_VehicleBound(values[k, np.arange(values.shape[1])], P[k], hi, lo, zhi, zlo))
    return out


def worst_point(check: RobustSetCheck, bounds: list[_VehicleBound]) -> tuple[np.ndarray, float, float, int]:
    """From per-vehicle values at real points: ``(x, a_0, float64 violation, vehicle)`` of the largest
    ``bound_ij - b_ij`` (x: the two vehicles' points, the others at 0)."""
    best: tuple[np.ndarray, float, float, int] | None = None
    cB = check.sets.C[:, 1] * check.dt
    for i, vb in enumerate(bounds):
        up = cB >= 0.0
        total = vb.own + np.where(up, cB * vb.u_hi, cB * vb.u_lo) - check.sets.b[i]
        j = int(np.argmax(total))
        x = np.zeros(2 * check.vehicles)
        x[2 * i: 2 * i + 2] = vb.own_z[j]
        a0 = 0.0
        if i == 0:
            a0 = check.a_max if up[j] else -check.a_max
        else:
            zp = vb.u_hi_z if up[j] else vb.u_lo_z
            assert zp is not None
            x[2 * i - 2: 2 * i] = zp
        value = float(check.violation(ROBUST_SET_INVARIANCE, x[None], np.array([a0]))[0])
        if check.inside(x[None])[0] and (best is None or value > best[2]):
            best = (x, a0, value, i)
    assert best is not None
    return best


class RobustCheck(Protocol):
    """What rule 1 reads of a compiled ``robust_set`` (``RobustSetCheck``, the joint polytope's
    ``verifier.claims.robust_polytope.PolytopeCheck``)."""

    @property
    def a_max(self) -> float: ...

    def violation(self, condition: str, X: np.ndarray, a0: np.ndarray) -> np.ndarray: ...

    def margin(self, condition: str, x: np.ndarray, a0: float) -> float: ...

    def inside(self, X: np.ndarray) -> np.ndarray: ...


def robust_set_beyond_roundoff(check: RobustCheck, condition: str, result: ConditionResult) -> ConditionResult:
    """Rule 1 of the claim stage for the product set and the joint polytope: a ``violated`` result stays so only
    where its state is strictly inside P and its float64 violation, re-evaluated here, exceeds its rounding
    bound."""
    if (result.status is not Status.VIOLATED or result.counterexample is None or result.disturbance is None
            or result.max_violation is None):
        return result
    x = np.asarray(result.counterexample, dtype=np.float64)
    a0 = float(result.disturbance[0])
    value = float(check.violation(condition, x[None], np.array([a0]))[0])
    m = check.margin(condition, x, a0)
    if value > m and abs(a0) <= check.a_max and bool(check.inside(x[None])[0]):
        return result
    return result.model_copy(update={
        "status": Status.UNKNOWN, "counterexample": None, "worst_point": result.counterexample,
        "message": (f"the float64 violation {value:.3g} is within its rounding error {m:.3g} (or the point is not "
                    "strictly inside P): not a counterexample; " + result.message),
    })
