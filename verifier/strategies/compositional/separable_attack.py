"""The attack on a separable certificate: sampling and projected gradient on V in R^2N, before any MILP.

The same search as ``verifier.strategies.attack`` (issue 19: the compositional path had none), with the violation
and its gradient computed vehicle by vehicle from W and pi (``verifier.compiled.separable_problem``), so a state of
a 100-vehicle platoon costs 2N small forward passes, not one pass of the dense expansion.  Every point it
returns is re-evaluated by ``SeparableProblem.violation``, the reference float64 pass.

Gradients (exact almost everywhere; the networks are piecewise linear), with ``x_i+ = A x_i + B (u_{i-1}
- u_i)``, ``u_i = pi(x_i)`` and ``G_i = c_i grad W(x_i+)``:

    d/dx_i [V(f(x)) - (1 - eps2) V(x)] = A^T G_i - (1 - eps2) c_i grad W(x_i)
                                         + grad pi(x_i) (B . G_{i+1} - B . G_i)      (G_{N+1} = 0)
"""

from __future__ import annotations

import numpy as np

from verifier.compiled.separable_problem import SeparableProblem
from verifier.options import Condition
from verifier.strategies.attack import AttackResult, _Net, attack


class SeparableObjective:
    """A condition's violation ``L(X)`` (shape (b,)) and its gradient (shape (b, 2N)) for a separable V."""

    def __init__(self, problem: SeparableProblem, condition: Condition):
        self.problem, self.condition = problem, condition
        self.W = _Net(problem.W)
        self.pi = _Net(problem.controller)

    def _W_and_grad(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``sum_i c_i W(x_i)`` (b,) and its gradient (b, 2N)."""
        b, N = X.shape[0], self.problem.vehicles
        rows = X.reshape(-1, 2)
        Y, masks = self.W.forward(rows)
        G = self.W.vjp(np.ones((rows.shape[0], 1)), masks).reshape(b, N, 2)
        c = self.problem.weights
        return Y[:, 0].reshape(b, N) @ c, (G * c[None, :, None]).reshape(b, 2 * N)

    def value_and_grad(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = self.problem
        Vx, gVx = self._W_and_grad(X)
        if self.condition == "positivity":
            return p.eps1 * np.abs(X).sum(axis=1) - Vx, p.eps1 * np.sign(X) - gVx
        b, N = X.shape[0], p.vehicles
        U, mu = self.pi.forward(X.reshape(-1, 2))
        U = U[:, 0].reshape(b, N)
        du = np.concatenate([np.zeros((b, 1)), U[:, :-1]], axis=1) - U
        Z = X.reshape(b, N, 2)
        nxt = np.stack([Z[:, :, 0] + p.dt * Z[:, :, 1], Z[:, :, 1] + p.dt * du], axis=2).reshape(b, 2 * N)
        Vn, gVn = self._W_and_grad(nxt)
        Gn = gVn.reshape(b, N, 2)
        grad = np.einsum("bnk,kj->bnj", Gn, p.A2) - (1.0 - p.eps2) * gVx.reshape(b, N, 2)
        bg = Gn @ p.B2  # (b, N): B . G_i
        nxt_bg = np.concatenate([bg[:, 1:], np.zeros((b, 1))], axis=1)
        gu = (nxt_bg - bg).reshape(-1, 1)
        grad += self.pi.vjp(gu, mu).reshape(b, N, 2)
        return Vn - (1.0 - p.eps2) * Vx, grad.reshape(b, 2 * N)

    def values(self, X: np.ndarray) -> np.ndarray:
        """``L(X)`` without the gradient, the same arithmetic as ``value_and_grad``'s value (the sampling and
        the coordinate search need no gradient: at N = 100 the vector-Jacobian products were a third of
        the attack's time)."""
        p = self.problem
        b, N = X.shape[0], p.vehicles
        Vx = self.W.forward(X.reshape(-1, 2))[0][:, 0].reshape(b, N) @ p.weights
        if self.condition == "positivity":
            return p.eps1 * np.abs(X).sum(axis=1) - Vx
        U = self.pi.forward(X.reshape(-1, 2))[0][:, 0].reshape(b, N)
        du = np.concatenate([np.zeros((b, 1)), U[:, :-1]], axis=1) - U
        Z = X.reshape(b, N, 2)
        nxt = np.stack([Z[:, :, 0] + p.dt * Z[:, :, 1], Z[:, :, 1] + p.dt * du], axis=2).reshape(-1, 2)
        Vn = self.W.forward(nxt)[0][:, 0].reshape(b, N) @ p.weights
        return Vn - (1.0 - p.eps2) * Vx

    def value(self, X: np.ndarray) -> np.ndarray:
        """The reference float64 violation (``SeparableProblem.violation``)."""
        return self.problem.violation(self.condition, X)


def attack_separable(problem: SeparableProblem, condition: Condition, time_s: float) -> AttackResult:
    """One round of ``verifier.strategies.attack.attack`` on the whole region, stopping at the first violation."""
    return attack(problem, condition, problem.lower, problem.upper, time_s,  # type: ignore[arg-type]
                  stop_at_violation=True, rounds=1, objective=SeparableObjective(problem, condition))
