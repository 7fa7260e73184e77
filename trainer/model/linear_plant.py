"""An own linear system for the trainer (``python -m trainer --system SYSTEM.json``, issue 33).

``LinearPlant`` is ``x+ = A x + B u`` (A (n, n), B (n, m)), the controller seeing the whole state; its
torch dynamics are ``trainer.model.dynamics.LinearDynamics``.

The linear start (``--init linear``, the default) is the discrete LQR controller ``u = K x`` (``Q = I``,
``R = I``: ``K = -(R + B^T P B)^{-1} B^T P A``, P from the discrete algebraic Riccati equation) and
``V = ||T x||_1`` with T the inverse of the closed loop ``M = A + B K``'s real eigenbasis (a complex pair
``a +- i b`` contributes the columns ``a``, ``b``), so that ``||T M T^{-1}||_1`` is ``max |lambda|`` for
real eigenvalues and at most ``sqrt(2) |lambda|`` for a pair; T is scaled so that
``||T x||_1 >= 4 eps1 ||x||_1``, as the platoon's start.  When that norm does not contract (an
ill-conditioned or defective eigenbasis) the start is refused in one line (``--init random`` trains from
PyTorch's initial weights instead).  numpy and scipy only: no torch at import.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from trainer.model.linear_init import LinearLyapunov, induced_l1
from verifier.model.certificate import LinearSystem

Matrix = tuple[tuple[float, ...], ...]


@dataclass(frozen=True)
class LinearPlant:
    """``x+ = A x + B u``: ``A`` (n, n), ``B`` (n, m) as tuples of rows (the saved configuration's form)."""

    A: Matrix
    B: Matrix

    @staticmethod
    def of(system: LinearSystem) -> LinearPlant:
        return LinearPlant(tuple(map(tuple, system.A)), tuple(map(tuple, system.B)))

    @staticmethod
    def from_dict(data: dict[str, Any]) -> LinearPlant:
        return LinearPlant(tuple(map(tuple, data["A"])), tuple(map(tuple, data["B"])))

    @property
    def n(self) -> int:
        return len(self.A)

    @property
    def m(self) -> int:
        return len(self.B[0])

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(self.A, dtype=np.float64), np.asarray(self.B, dtype=np.float64)

    def model(self) -> LinearSystem:
        """The certificate's system."""
        return LinearSystem(kind="linear", A=[list(r) for r in self.A], B=[list(r) for r in self.B])


def lqr_gain(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """The discrete LQR gain ``K`` (m, n) of ``Q = I``, ``R = I`` (``u = K x``; module doc)."""
    from scipy.linalg import solve_discrete_are

    n, m = B.shape
    try:
        P = solve_discrete_are(A, B, np.eye(n), np.eye(m))
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(f"the linear start: no LQR gain for this (A, B) ({exc}); is (A, B) stabilisable? "
                         "(--init random starts from PyTorch's weights)") from None
    return -np.linalg.solve(np.eye(m) + B.T @ P @ B, B.T @ P @ A)


def real_eigenbasis(M: np.ndarray) -> np.ndarray:
    """Real columns spanning M's eigenvectors: each real eigenvector, and ``(Re v, Im v)`` once per pair."""
    lam, V = np.linalg.eig(M)
    cols: list[np.ndarray] = []
    done = np.zeros(len(lam), dtype=bool)
    for i, value in enumerate(lam):
        if done[i]:
            continue
        if abs(value.imag) <= 1e-12 * max(1.0, abs(value)):
            cols.append(V[:, i].real)
        else:
            cols += [V[:, i].real, V[:, i].imag]
            j = int(np.argmin(np.where(done, np.inf, np.abs(lam - np.conj(value)))))  # its conjugate
            done[j] = True
        done[i] = True
    return np.stack(cols, axis=1)


def plant_start(plant: LinearPlant, eps1: float, target: float = 0.995) -> tuple[np.ndarray, LinearLyapunov]:
    """``(K (m, n), V = ||T x||_1)`` of the linear start (module doc); ValueError when T does not contract
    below ``target``."""
    A, B = plant.arrays()
    K = lqr_gain(A, B)
    M = A + B @ K
    P = real_eigenbasis(M)
    if np.linalg.cond(P) > 1e8:
        raise ValueError("the linear start: the LQR closed loop's eigenbasis is (nearly) defective; "
                         "use --init random")
    T = np.linalg.inv(P)
    contraction = induced_l1(T @ M @ P)
    if contraction >= target:
        raise ValueError(f"the linear start: ||T M T^-1||_1 = {contraction:.4f} in the LQR closed loop's eigenbasis "
                         f"does not contract below {target}; use --init random")
    pos = 1.0 / induced_l1(np.linalg.inv(T))
    T = T * (4.0 * eps1 / pos) if eps1 > 0 else T / pos
    return K, LinearLyapunov(T=T, contraction=contraction, positivity=1.0 / induced_l1(np.linalg.inv(T)))
