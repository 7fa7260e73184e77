"""Closed-form starting weights: the linear controller u = k^T x_i and an l1-norm Lyapunov function.

Both are exact leaky-ReLU networks (slope a, no biases):

* ``k^T x = (sigma(y) - sigma(-y)) / (1 + a)`` with ``y = k^T x`` (``sigma(z) - sigma(-z) = (1 + a) z``),
  so the controller's two hidden layers carry ``+-k^T x`` and its output layer undoes the factor.
* ``||T x||_1 = sum_j (sigma(z_j) + sigma(-z_j)) / (1 - a)`` with ``z = T x``; the second hidden layer
  adds each pair (the sums are ``>= 0``, where sigma is the identity).

With ``u_i = k^T x_i`` the platoon's closed loop (paper eq. 5) is linear, ``x+ = (A + B K) x``, block
lower-triangular with diagonal blocks ``M0 = A - B k^T`` (k = (1, 2), dt = 0.1: a double eigenvalue
0.9) and sub-diagonal coupling blocks ``C = B k^T``.  ``V = ||T x||_1`` decreases by the factor
``||T (A + B K) T^{-1}||_1`` (the induced l1 norm, max column sum), and ``V >= ||x||_1 / ||T^{-1}||_1``.
``T`` is block-diagonal, ``T_i = rho^(i-1) T0`` with ``T0`` the scaled Jordan basis of ``M0``; ``(eps, rho)``
is chosen on a grid (see docs/trainer.md).  numpy only: no torch here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from verifier.compiled.linear import PAPER_GAINS, closed_loop_matrix, induced_l1, jordan_basis, linear_network_weights

__all__ = ["LinearLyapunov", "closed_loop_matrix", "controller_layers", "critically_damped_gains", "induced_l1",
           "l1_lyapunov", "lyapunov_layers"]


@dataclass(frozen=True)
class LinearLyapunov:
    """``V(x) = ||T x||_1``: ``T`` (2N, 2N); ``contraction = ||T M T^{-1}||_1``; ``positivity = 1/||T^{-1}||_1``."""

    T: np.ndarray
    contraction: float
    positivity: float


def l1_lyapunov(
    vehicles: int, dt: float, k: tuple[float, float] = PAPER_GAINS, target: float = 0.95, eps1: float = 0.01
) -> LinearLyapunov:
    """A block-diagonal ``T`` with ``||T (A + B K) T^{-1}||_1 <= target`` (if the grid reaches it), the
    largest coupling ratio ``rho`` that does, scaled so that ``||T x||_1 >= 4 eps1 ||x||_1``."""
    M = closed_loop_matrix(vehicles, dt, k)
    M0 = M[:2, :2]
    best: tuple[float, float, np.ndarray] | None = None
    for rho in np.linspace(1.0, 0.02, 50):
        for eps in np.geomspace(0.3, 0.003, 40):
            Ti0 = jordan_basis(M0, eps)
            T0 = np.linalg.inv(Ti0)
            T = np.kron(np.diag(rho ** np.arange(vehicles)), T0)
            c = induced_l1(T @ M @ np.linalg.inv(T))
            if best is None or c < best[0] - 1e-12:
                best = (c, rho, T)
        if best is not None and best[0] <= target:
            break
    assert best is not None
    c, _, T = best
    pos = 1.0 / induced_l1(np.linalg.inv(T))
    T = T * (4.0 * eps1 / pos) if eps1 > 0 else T / pos
    pos = 1.0 / induced_l1(np.linalg.inv(T))
    return LinearLyapunov(T=T, contraction=c, positivity=pos)


def critically_damped_gains(pole: float, dt: float) -> tuple[float, float]:
    """Gains k (1/s^2, 1/s) that give ``A - B k^T`` the double eigenvalue ``pole``: k = ((1-p)^2/dt^2, 2(1-p)/dt)."""
    return ((1.0 - pole) ** 2 / dt**2, 2.0 * (1.0 - pole) / dt)


def controller_layers(k: tuple[float, float], hidden: int, slope: float) -> list[np.ndarray]:
    """Bias-free weights ``[W1 (h, 2), W2 (h, h), W3 (1, h)]`` with ``net(x) = k^T x`` exactly (h >= 2)."""
    if hidden < 2:
        raise ValueError("the linear controller needs at least 2 neurons per hidden layer")
    return linear_network_weights(np.asarray([k], dtype=np.float64), slope, hidden_layers=2, width=hidden)


def lyapunov_layers(T: np.ndarray, hidden: int, slope: float) -> list[np.ndarray]:
    """Bias-free weights ``[W1 (h, n), W2 (h, h), W3 (1, h)]`` with ``net(x) = ||T x||_1`` (needs h >= 2 m)."""
    m, n = T.shape
    if hidden < 2 * m:
        raise ValueError(
            f"V = ||T x||_1 with T of {m} rows needs {2 * m} neurons per hidden layer, got {hidden} "
            f"(pass --lyapunov-hidden {2 * m})"
        )
    W1 = np.zeros((hidden, n))
    W1[:m], W1[m : 2 * m] = T, -T
    W2 = np.zeros((hidden, hidden))
    for j in range(m):
        W2[j, j] = W2[j, m + j] = 1.0
    W3 = np.zeros((1, hidden))
    W3[0, :m] = 1.0 / (1.0 - slope)
    return [W1, W2, W3]
