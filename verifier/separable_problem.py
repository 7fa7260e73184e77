"""A separable certificate compiled once: W, h and pi as arrays, the vehicles' boxes and weights.

``V(x) = sum_i c_i W(x_i)`` for an N-vehicle platoon (``verifier.certificate.SeparableLyapunov``).  Every
compositional MILP, the attack on the whole platoon and every float64 re-check read this object, never
the pydantic model, and nothing here expands V into one dense network (``Problem.from_certificate`` does
that, for ``--strategy monolithic``): the evaluations below cost O(N) per state.

Shapes: a batch of platoon states ``X`` is ``(batch, 2N)``, vehicle i's error ``x_i = X[:, 2i:2i+2]``
(spacing error [m], speed error [m/s]); the closed loop is paper eq. 5,
``x_i(k+1) = A x_i + B (pi(x_{i-1}) - pi(x_i))`` with ``pi(x_0) = 0`` for the leader.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from verifier.certificate import Certificate, PlatoonSystem, SeparableLyapunov
from verifier.options import Condition
from verifier.problem import CompiledNetwork, claim_violation
from verifier.roundoff import abs_forward

Box = tuple[np.ndarray, np.ndarray]


def _batch(X: np.ndarray) -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    return X[None, :] if X.ndim == 1 else X


def box_key(box: Box | None) -> bytes:
    """A hashable key of a vehicle box (``None``: the leader, whose error is 0)."""
    return b"leader" if box is None else np.concatenate(box).tobytes()


@dataclass(frozen=True)
class SeparableProblem:
    """A separable certificate as arrays.

    ``W``, ``h``: bias-free scalar networks R^2 -> R; ``controller``: pi with its clamp; ``weights``: c_i,
    shape (N,); ``lower``/``upper``: the region, shape (2N,); ``dt`` [s]; ``eps1``, ``eps2``: the claim.
    ``lyapunov`` is W (what ``verifier.claims`` asks of V: ``has_bias``) and ``inputs`` the coordinates
    each controller copy reads (what ``verifier.splitting.homogeneous_scale`` asks of a problem).
    """

    W: CompiledNetwork
    h: CompiledNetwork
    controller: CompiledNetwork
    weights: np.ndarray
    dt: float
    lower: np.ndarray
    upper: np.ndarray
    eps1: float
    eps2: float

    @classmethod
    def from_certificate(cls, cert: Certificate) -> SeparableProblem:
        lyap = cert.lyapunov
        if not isinstance(lyap, SeparableLyapunov) or not isinstance(cert.system, PlatoonSystem):
            raise ValueError("the compositional strategy needs a separable V (lyapunov.kind: separable)")
        lower, upper = cert.region.arrays()
        return cls(CompiledNetwork.from_model(lyap.network), CompiledNetwork.from_model(lyap.supply),
                   CompiledNetwork.from_model(cert.controller), np.asarray(lyap.weights, dtype=np.float64),
                   float(cert.system.dt), lower, upper, float(cert.eps1), float(cert.eps2))

    # ---- structure ---------------------------------------------------------------------------------

    @property
    def vehicles(self) -> int:
        return int(self.weights.shape[0])

    @property
    def lyapunov(self) -> CompiledNetwork:
        return self.W

    @property
    def inputs(self) -> tuple[np.ndarray, ...]:
        return tuple(np.array([2 * i, 2 * i + 1]) for i in range(self.vehicles))

    @property
    def state_dim(self) -> int:
        return 2 * self.vehicles

    def box(self, i: int) -> Box:
        """Vehicle i's box (0-based i): shapes (2,), (2,)."""
        return self.lower[2 * i: 2 * i + 2], self.upper[2 * i: 2 * i + 2]

    @property
    def boxes(self) -> list[Box]:
        return [self.box(i) for i in range(self.vehicles)]

    def distinct_boxes(self) -> list[tuple[Box, list[int]]]:
        """Each distinct vehicle box with the vehicles (0-based) that have it."""
        groups: dict[bytes, tuple[Box, list[int]]] = {}
        for i, b in enumerate(self.boxes):
            groups.setdefault(box_key(b), (b, []))[1].append(i)
        return list(groups.values())

    @property
    def decay_ratios(self) -> np.ndarray:
        """``q_i = c_{i+1} / c_i`` for i = 1..N, with ``q_N = 0``: shape (N,)."""
        c = self.weights
        return np.append(c[1:] / c[:-1], 0.0)

    @property
    def A2(self) -> np.ndarray:
        return np.array([[1.0, self.dt], [0.0, 1.0]])

    @property
    def B2(self) -> np.ndarray:
        return np.array([0.0, self.dt])

    # ---- float64 evaluations -----------------------------------------------------------------------

    def vehicle_rows(self, X: np.ndarray) -> np.ndarray:
        """``X`` (batch, 2N) as (batch * N, 2) rows, vehicle-major within each state."""
        return _batch(X).reshape(-1, 2)

    def u(self, X: np.ndarray) -> np.ndarray:
        """Every vehicle's input ``pi(x_i)`` [m/s^2]: shape (batch, N)."""
        X = _batch(X)
        return self.controller(self.vehicle_rows(X))[:, 0].reshape(X.shape[0], self.vehicles)

    def f(self, X: np.ndarray) -> np.ndarray:
        """The closed loop (paper eq. 5): shape (batch, 2N)."""
        X = _batch(X)
        U = self.u(X)
        du = np.concatenate([np.zeros((X.shape[0], 1)), U[:, :-1]], axis=1) - U
        Z = X.reshape(X.shape[0], self.vehicles, 2)
        nxt = np.stack([Z[:, :, 0] + self.dt * Z[:, :, 1], Z[:, :, 1] + self.dt * du], axis=2)
        return nxt.reshape(X.shape[0], -1)

    def per_vehicle_W(self, X: np.ndarray) -> np.ndarray:
        """``W(x_i)``: shape (batch, N)."""
        X = _batch(X)
        return self.W(self.vehicle_rows(X))[:, 0].reshape(X.shape[0], self.vehicles)

    def V(self, X: np.ndarray) -> np.ndarray:
        """``V(X) = sum_i c_i W(x_i)``: shape (batch,)."""
        return self.per_vehicle_W(X) @ self.weights

    def positivity_violation(self, X: np.ndarray) -> np.ndarray:
        """``eps1 ||x||_1 - V(x)`` (paper eq. 7a): shape (batch,); > 0 means violated."""
        X = _batch(X)
        return self.eps1 * np.abs(X).sum(axis=1) - self.V(X)

    def decrease_violation(self, X: np.ndarray) -> np.ndarray:
        """``V(f(x)) - (1 - eps2) V(x)`` (paper eq. 7b): shape (batch,); > 0 means violated."""
        X = _batch(X)
        return self.V(self.f(X)) - (1.0 - self.eps2) * self.V(X)

    def violation(self, condition: Condition, X: np.ndarray) -> np.ndarray:
        """The violation of ``condition`` at every row of ``X``: shape (batch,)."""
        return claim_violation(self, condition, X)

    def magnitude(self, condition: Condition, X: np.ndarray) -> np.ndarray:
        """The sum of the absolute values of the terms of ``violation`` (the scale of its float64 rounding
        error, ``verifier.roundoff``): shape (batch,)."""
        X = _batch(X)
        c = self.weights
        absW = abs_forward(self.W, self.vehicle_rows(np.abs(X))).reshape(X.shape[0], -1) @ c
        if condition == "positivity":
            return self.eps1 * np.abs(X).sum(axis=1) + absW
        absU = abs_forward(self.controller, self.vehicle_rows(np.abs(X)))[:, 0].reshape(X.shape[0], -1)
        Z = np.abs(X).reshape(X.shape[0], self.vehicles, 2)
        prev = np.concatenate([np.zeros((X.shape[0], 1)), absU[:, :-1]], axis=1)
        nxt = np.stack([Z[:, :, 0] + self.dt * Z[:, :, 1], Z[:, :, 1] + self.dt * (prev + absU)], axis=2)
        absWn = abs_forward(self.W, nxt.reshape(-1, 2)).reshape(X.shape[0], -1) @ c
        return absWn + absW

    @property
    def depth(self) -> int:
        """The longest chain of dot products in one evaluation (for ``verifier.roundoff``)."""
        fan = sum(Wm.shape[1] + 1 for Wm, _ in self.W.layers)
        return fan + sum(Wm.shape[1] + 1 for Wm, _ in self.controller.layers) + self.vehicles + 8
