"""Exact float64 forward passes: networks, controller with clamp, closed-loop step, violations.

These are the plain evaluations that every solver answer is re-checked against.  All functions take a
batch ``X`` of shape ``(batch, n)`` (a single point of shape ``(n,)`` is promoted) and are vectorised.
"""

from __future__ import annotations

import numpy as np

from verifier.certificate import Certificate, ControllerNetwork, Network, SeparableLyapunov
from verifier.closed_loop import closed_loop


def _batch(X: np.ndarray) -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    return X[None, :] if X.ndim == 1 else X


def network_forward(net: Network, X: np.ndarray) -> np.ndarray:
    """``net(X)``: shape ``(batch, out)``; leaky ReLU after every layer but the last."""
    Y = _batch(X)
    alpha = net.activation.slope
    layers = net.arrays()
    for k, (W, b) in enumerate(layers):
        Y = Y @ W.T + b
        if k < len(layers) - 1:
            Y = np.maximum(Y, alpha * Y)
    return Y


def controller_forward(net: ControllerNetwork, X: np.ndarray) -> np.ndarray:
    """``clamp(net(X), lower, upper)``: shape ``(batch, out)``."""
    U = network_forward(net, X)
    if net.output_bounds is not None:
        U = np.clip(U, np.asarray(net.output_bounds.lower), np.asarray(net.output_bounds.upper))
    return U


def separable_values(lyap: SeparableLyapunov, X: np.ndarray) -> np.ndarray:
    """``sum_i c_i W(x_i)`` with x_i = X[:, 2i:2i+2]: shape ``(batch,)``."""
    X = _batch(X)
    N = len(lyap.weights)
    per = network_forward(lyap.network, X.reshape(-1, 2))[:, 0].reshape(X.shape[0], N)
    return per @ np.asarray(lyap.weights, dtype=np.float64)


def lyapunov_values(cert: Certificate, X: np.ndarray) -> np.ndarray:
    """``V(X)``: shape ``(batch,)``."""
    if isinstance(cert.lyapunov, SeparableLyapunov):
        return separable_values(cert.lyapunov, X)
    return network_forward(cert.lyapunov, X)[:, 0]


def control_inputs(cert: Certificate, X: np.ndarray) -> np.ndarray:
    """The stacked inputs ``u(X)`` of every controller copy: shape ``(batch, m_total)``."""
    X = _batch(X)
    loop = closed_loop(cert)
    return np.concatenate([controller_forward(cert.controller, X[:, idx]) for idx in loop.inputs], axis=1)


def successor(cert: Certificate, X: np.ndarray) -> np.ndarray:
    """``f(X) = A X + B u(X)``: shape ``(batch, n)``."""
    X = _batch(X)
    loop = closed_loop(cert)
    return X @ loop.A.T + control_inputs(cert, X) @ loop.B.T


def positivity_violation(cert: Certificate, X: np.ndarray) -> np.ndarray:
    """``eps1 * ||x||_1 - V(x)`` (paper eq. 7a): shape ``(batch,)``; > 0 means violated."""
    X = _batch(X)
    return cert.eps1 * np.abs(X).sum(axis=1) - lyapunov_values(cert, X)


def decrease_violation(cert: Certificate, X: np.ndarray) -> np.ndarray:
    """``V(f(x)) - (1 - eps2) V(x)`` (paper eq. 7b): shape ``(batch,)``; > 0 means violated."""
    X = _batch(X)
    return lyapunov_values(cert, successor(cert, X)) - (1.0 - cert.eps2) * lyapunov_values(cert, X)


VIOLATIONS = {"positivity": positivity_violation, "decrease": decrease_violation}
