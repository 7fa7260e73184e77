"""The closed-loop system of a certificate as arrays: ``f(x) = A x + B u(x)``.

``u(x)`` stacks the outputs of ``len(inputs)`` copies of the controller, copy j seeing ``x[inputs[j]]``.
For a platoon (paper eq. 5) there are N copies, copy i sees x_i = x[2i:2i+2] and B is the 2N x N matrix
whose block column i is ``-B`` in vehicle i's rows and ``+B`` in vehicle i+1's rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from verifier.certificate import Certificate, PlatoonSystem


@dataclass(frozen=True)
class ClosedLoop:
    """``A`` (n, n), ``B`` (n, m_total), ``inputs``: per controller copy the state indices it reads."""

    A: np.ndarray
    B: np.ndarray
    inputs: tuple[np.ndarray, ...]

    @property
    def state_dim(self) -> int:
        return self.A.shape[0]


def platoon_matrices(vehicles: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The platoon's error dynamics ``(A_bar (2N, 2N), B_bar (2N, N))`` of paper eq. 5 (dt in s)."""
    A = np.kron(np.eye(vehicles), np.array([[1.0, dt], [0.0, 1.0]]))
    B = np.zeros((2 * vehicles, vehicles))
    for i in range(vehicles):
        B[2 * i + 1, i] = -dt
        if i + 1 < vehicles:
            B[2 * (i + 1) + 1, i] = dt
    return A, B


def closed_loop(cert: Certificate) -> ClosedLoop:
    """The arrays of ``cert.system``."""
    system = cert.system
    if isinstance(system, PlatoonSystem):
        A, B = platoon_matrices(system.vehicles, system.dt)
        inputs = tuple(np.array([2 * i, 2 * i + 1]) for i in range(system.vehicles))
        return ClosedLoop(A, B, inputs)
    A = np.asarray(system.A, dtype=np.float64)
    B = np.asarray(system.B, dtype=np.float64)
    return ClosedLoop(A, B, (np.arange(A.shape[0]),))
