"""Linear forms, written once: the platoon's matrices, the induced l1 norm, the closed loop of a linear
controller, the Jordan basis that makes ``||T x||_1`` contract, and linear maps as leaky-ReLU networks.

Used by the verifier (``known_cases``), the trainer (``trainer.model.linear_init``) and the platoon package
(``PAPER_GAINS``).  numpy only.

Exact leaky-ReLU identities (``sigma(z) = max(a z, z)``, ``0 <= a < 1``):

* ``(sigma(z) - sigma(-z)) / (1 + a) = z``  (a linear map is a network);
* ``(sigma(z) + sigma(-z)) / (1 - a) = |z|`` (an l1 norm is a network).
"""

from __future__ import annotations

import numpy as np

PAPER_GAINS: tuple[float, float] = (1.0, 2.0)
"""The paper's gains k = (k_p [1/s^2], k_v [1/s]) of ``u_i = k^T x_i``, used for every experiment."""


def platoon_matrices(vehicles: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The platoon's error dynamics ``(A_bar (2N, 2N), B_bar (2N, N))`` of paper eq. 5 (dt in s).

    Vehicle i's state is ``x_i = (p_{i-1} - p_i - d, v_{i-1} - v_i)``; block column i of ``B_bar`` is
    ``-B`` in vehicle i's rows and ``+B`` in vehicle i+1's rows, ``B = (0, dt)``.
    """
    A = np.kron(np.eye(vehicles), np.array([[1.0, dt], [0.0, 1.0]]))
    B = np.zeros((2 * vehicles, vehicles))
    for i in range(vehicles):
        B[2 * i + 1, i] = -dt
        if i + 1 < vehicles:
            B[2 * (i + 1) + 1, i] = dt
    return A, B


def closed_loop_matrix(vehicles: int, dt: float, k: tuple[float, float] = PAPER_GAINS) -> np.ndarray:
    """``A_bar + B_bar K`` (2N, 2N) of the platoon under ``u_i = k[0] x_i1 + k[1] x_i2`` (gains in 1/s^2, 1/s)."""
    A, B = platoon_matrices(vehicles, dt)
    K = np.kron(np.eye(vehicles), np.asarray(k, dtype=np.float64)[None, :])
    return A + B @ K


def induced_l1(M: np.ndarray) -> float:
    """The induced l1 norm of ``M``: its largest absolute column sum."""
    return float(np.abs(M).sum(axis=0).max())


def jordan_basis(M0: np.ndarray, eps: float) -> np.ndarray:
    """A real basis ``P`` (2, 2) of the 2x2 matrix ``M0`` in which it is (almost) diagonal.

    A double real eigenvalue: the Jordan chain ``(v, eps w)`` with ``(M0 - lam) w = v`` (so
    ``P^-1 M0 P = [[lam, eps], [0, lam]]``); distinct real eigenvalues: the eigenvectors.  Raises
    ``ValueError`` on complex eigenvalues.
    """
    tr, det = float(np.trace(M0)), float(np.linalg.det(M0))
    disc = tr * tr - 4.0 * det
    if disc < -1e-9:
        raise ValueError("the linear controller's closed-loop block has complex eigenvalues; choose other gains")
    if disc > 1e-9:
        _, vecs = np.linalg.eig(M0)
        return vecs.real
    lam = tr / 2.0  # a double eigenvalue: the (scaled) Jordan chain
    N0 = M0 - lam * np.eye(2)
    col = int(np.argmax(np.abs(N0).sum(axis=0)))
    w = np.eye(2)[:, col]
    v = N0 @ w
    return np.column_stack([v, eps * w])


def linear_network_weights(K: np.ndarray, negative_slope: float, hidden_layers: int = 1, width: int | None = None,
                           copies: int = 1) -> list[np.ndarray]:
    """Bias-free weights ``[W_1, ..., W_L, W_out]`` of a leaky-ReLU network equal to ``x -> K x`` exactly.

    ``K`` (m, n).  The first hidden layer carries ``(K x, -K x)`` (``copies`` times, each scaled by
    ``1/copies``: the same function with more neurons), each further hidden layer re-forms
    ``(y, -y)`` from the pairs, and the output is ``(sigma(y) - sigma(-y)) / (1 + a)`` summed over the
    copies.  ``width`` (>= 2 m copies) pads every hidden layer with zero neurons.
    """
    K = np.atleast_2d(np.asarray(K, dtype=np.float64))
    m, n = K.shape
    h0 = 2 * m * copies
    width = h0 if width is None else width
    if width < h0:
        raise ValueError(f"a linear map with {m} outputs needs at least {h0} neurons per hidden layer, got {width}")
    W1 = np.zeros((width, n))
    W1[:h0] = np.vstack([K, -K] * copies) / copies
    pair = np.hstack([np.eye(m), -np.eye(m)] * copies) / (1.0 + negative_slope)  # (m, h0): sums the copies into y
    weights = [W1]
    for _ in range(hidden_layers - 1):
        W = np.zeros((width, width))
        W[:m, :h0], W[m : 2 * m, :h0] = pair, -pair
        weights.append(W)
        pair = np.hstack([np.eye(m), -np.eye(m)]) / (1.0 + negative_slope)
        h0 = 2 * m
    out = np.zeros((m, width))
    out[:, :h0] = pair
    weights.append(out)
    return weights
