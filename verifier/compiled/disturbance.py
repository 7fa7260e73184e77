"""The platoon's bounded disturbance and safety data, compiled once (issue 30).

A platoon certificate may declare the leader's acceleration bound ``a_max`` [m/s^2] and a velocity
disturbance bound ``w_max`` [m/s] (``verifier.model.certificate.PlatoonSystem``).  With ``d = (a_0, w_1, ..., w_N)``
(shape ``(N + 1,)``, ``|a_0| <= a_max``, ``|w_i| <= w_max``) the error dynamics (paper eq. 5 with the
leader's input ``u_0 = a_0``) are affine in d:

    f(x, d) = A x + B u(x) + E d,   E[:, 0] = dt e_{x_12} (vehicle 1's speed error),  E[2i+1, 1+i] = 1.

``headway`` d [m] and ``min_gap`` g [m] define the safe set: every spacing error ``x_i1 >= g - d``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from verifier.model.certificate import Certificate, PlatoonSystem


@dataclass(frozen=True)
class Disturbance:
    """``d`` in the box ``[-bound, bound]`` (shape ``(p,)``) entering ``f(x, d) = A x + B u(x) + E d``;
    ``E`` (n, p).  ``leader_accel_max`` [m/s^2] and ``velocity_max`` [m/s]: the certificate's numbers."""

    E: np.ndarray
    bound: np.ndarray
    leader_accel_max: float
    velocity_max: float

    def scaled(self, x_scale: float) -> Disturbance:
        """The same disturbance for the state ``y = x / x_scale`` (``verifier.compiled.scaling``; exact for a power of
        two)."""
        return Disturbance(self.E, self.bound / x_scale, self.leader_accel_max, self.velocity_max)

    def offset(self, D: np.ndarray) -> np.ndarray:
        """``E d`` for every row of ``D`` (shape ``(batch, p)``): shape ``(batch, n)``."""
        return np.atleast_2d(np.asarray(D, dtype=np.float64)) @ self.E.T


@dataclass(frozen=True)
class Safety:
    """The safe set ``x[spacing] >= min_gap - headway`` (m); ``spacing``: the spacing errors' indices."""

    headway: float
    min_gap: float | None
    spacing: np.ndarray


def platoon_disturbance(system: PlatoonSystem) -> Disturbance | None:
    """The system's ``Disturbance`` (see the module doc), None where it declares none (a_max = w_max = 0)."""
    if not system.disturbed:
        return None
    N = system.vehicles
    E = np.zeros((2 * N, N + 1))
    E[1, 0] = system.dt
    E[2 * np.arange(N) + 1, 1 + np.arange(N)] = 1.0
    a_max, w_max = float(system.leader_accel_max or 0.0), float(system.velocity_disturbance_max or 0.0)
    bound = np.concatenate([[a_max], np.full(N, w_max)])
    return Disturbance(E, bound, a_max, w_max)


def platoon_safety(system: PlatoonSystem) -> Safety | None:
    """The safe set of a system that declares a headway, else None."""
    if system.headway is None:
        return None
    return Safety(float(system.headway), None if system.min_gap is None else float(system.min_gap),
                  2 * np.arange(system.vehicles))


def from_certificate(cert: Certificate) -> tuple[Disturbance | None, Safety | None]:
    """``(disturbance, safety)`` of a certificate (both None for a linear system)."""
    if not isinstance(cert.system, PlatoonSystem):
        return None, None
    return platoon_disturbance(cert.system), platoon_safety(cert.system)


GRID = 9
"""Leader accelerations per sampled state in the sampling pass (``grid``): evenly spaced on [-a_max, a_max]."""


def grid(dist: Disturbance, count: int = GRID, seed: int = 0) -> np.ndarray:
    """Disturbances the sampling pass tries at every sampled state: a_0 on ``count`` evenly spaced values of
    [-a_max, a_max] (0 among them for odd ``count``), each with the velocity disturbances at 0, at +-w_max
    and at 8 seeded random corners (where w_max > 0): shape ``(k, p)``."""
    a = dist.bound[0] * np.linspace(-1.0, 1.0, count) if dist.bound[0] > 0.0 else np.zeros(1)
    w = dist.bound[1:]
    p = w.shape[0]
    corners = [np.zeros(p)]
    if np.any(w > 0.0):
        rng = np.random.default_rng(seed)
        corners += [w, -w] + [w * rng.choice([-1.0, 1.0], size=p) for _ in range(8)]
    return np.array([np.concatenate([[a0], c]) for a0 in a for c in corners])
