"""Float64 evaluations of a compiled separable problem at O(N) per state (no dense expansion).

``SeparableEvaluations`` is the part of ``verifier.compiled.separable_problem.SeparableProblem`` that evaluates:
V, the controller, the closed loop, the claim's violations and the scale of their rounding error.  Every
attack, every float64 re-check of a solver point and every counterexample goes through it.

Shapes: a batch of platoon states ``X`` is ``(batch, 2N)``, vehicle i's error ``x_i = X[:, 2i:2i+2]``
(spacing error [m], speed error [m/s]); the closed loop is paper eq. 5,
``x_i(k+1) = A x_i + B (pi(x_{i-1}) - pi(x_i))`` with ``pi(x_0) = 0`` for the leader.
"""

from __future__ import annotations

import numpy as np

from verifier.compiled.problem import CompiledNetwork, claim_violation
from verifier.compiled.roundoff import abs_forward
from verifier.kinds import Condition


def _batch(X: np.ndarray) -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    return X[None, :] if X.ndim == 1 else X


class SeparableEvaluations:
    """The evaluations of ``V(x) = sum_i c_i W(x_i)`` and its claim; what they read of the problem:"""

    W: CompiledNetwork
    controller: CompiledNetwork
    weights: np.ndarray
    dt: float
    eps1: float
    eps2: float

    @property
    def vehicles(self) -> int:
        return int(self.weights.shape[0])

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

    violation = claim_violation
    """``violation(condition, X)``: the violation of ``condition`` at every row of ``X``, shape (batch,);
    the one dispatch ``verifier.compiled.problem.Problem`` uses too."""

    def magnitude(self, condition: Condition, X: np.ndarray) -> np.ndarray:
        """The sum of the absolute values of the terms of ``violation`` (the scale of its float64 rounding
        error, ``verifier.compiled.roundoff``): shape (batch,)."""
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
        """The longest chain of dot products in one evaluation (for ``verifier.compiled.roundoff``)."""
        fan = sum(Wm.shape[1] + 1 for Wm, _ in self.W.layers)
        return fan + sum(Wm.shape[1] + 1 for Wm, _ in self.controller.layers) + self.vehicles + 8
