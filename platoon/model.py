"""The heterogeneous vehicle model (paper eq. 1), the change of variable (eq. 3) and the error state (eq. 2).

Conventions: arrays are indexed ``[..., i]`` over vehicles i = 1..N (0-based in code); vehicle 1's
predecessor is the reference (virtual leader).  Positions in m, velocities in m/s, accelerations in
m/s^2, ``tau`` in s, ``dt`` in s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PlatoonModel:
    """N vehicles ``s_i(k+1) = [[1, dt], [0, 1 - dt/tau_i]] s_i(k) + [0, dt/tau_i] v_des_i(k)`` (eq. 1).

    ``tau``: shape (N,), the longitudinal delay of each vehicle [s]; ``dt``: time step [s];
    ``headway``: the constant distance headway d [m].
    """

    tau: np.ndarray
    dt: float
    headway: float

    def __post_init__(self) -> None:
        tau = np.asarray(self.tau, dtype=np.float64)
        if tau.ndim != 1 or tau.size == 0:
            raise ValueError(f"tau must be a non-empty 1-D array, got shape {tau.shape}")
        if np.any(tau <= 0.0):
            raise ValueError("tau must be positive")
        if self.dt <= 0.0:
            raise ValueError("dt must be positive")
        object.__setattr__(self, "tau", tau)

    @property
    def vehicles(self) -> int:
        """N, the number of vehicles."""
        return self.tau.size

    def step(self, p: np.ndarray, v: np.ndarray, v_des: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One step of eq. 1 without noise; ``p``, ``v``, ``v_des``: shape (..., N) [m, m/s, m/s]."""
        a = self.dt / self.tau
        return p + self.dt * v, (1.0 - a) * v + a * v_des


def v_des_from_accel(v: np.ndarray, u: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Eq. 3 inverted: the desired velocity ``v + tau u`` [m/s] that realises acceleration ``u`` [m/s^2]."""
    return v + tau * u


def accel_from_v_des(v: np.ndarray, v_des: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Eq. 3: ``u = (v_des - v) / tau`` [m/s^2], the acceleration over the next step."""
    return (v_des - v) / tau


def predecessors(x_ref: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The predecessor's value of each vehicle (..., N): ``x_ref`` (broadcast), then ``x[..., :-1]``."""
    lead = np.broadcast_to(np.asarray(x_ref, dtype=np.float64)[..., None], x.shape[:-1] + (1,))
    return np.concatenate([lead, x[..., :-1]], axis=-1)


def gaps(p_ref: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Gap ``p_{i-1} - p_i`` [m] to the predecessor (the reference for vehicle 1): shape (..., N)."""
    return predecessors(p_ref, p) - p


def error_state(
    p_ref: np.ndarray, v_ref: np.ndarray, p: np.ndarray, v: np.ndarray, headway: float
) -> np.ndarray:
    """Eq. 2: ``x_i = (p_{i-1} - p_i - d, v_{i-1} - v_i)``: shape (..., N, 2) [m, m/s]."""
    return np.stack([gaps(p_ref, p) - headway, predecessors(v_ref, v) - v], axis=-1)
