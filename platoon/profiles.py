"""Reference (virtual leader) velocity profiles and the reference trajectory they generate.

The reference is an exact double integrator: ``p_0(k+1) = p_0(k) + dt v_0(k)``, so its acceleration
``a_0(k) = (v_0(k+1) - v_0(k)) / dt`` is the ``u_0`` of the error dynamics (paper eq. 5 has u_0 = 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Reference:
    """The virtual leader's trajectory on the grid ``t = k dt``, k = 0..K.

    ``t``, ``p``, ``v``: shape (K+1,) [s, m, m/s]; ``a``: shape (K,) [m/s^2].
    """

    t: np.ndarray
    p: np.ndarray
    v: np.ndarray

    @property
    def a(self) -> np.ndarray:
        return np.diff(self.v) / np.diff(self.t)

    @property
    def steps(self) -> int:
        """K, the number of steps."""
        return self.t.size - 1


def reference_from_velocities(v: np.ndarray, dt: float, p0: float = 0.0) -> Reference:
    """Integrate velocities ``v`` (shape (K+1,), m/s) with the forward-Euler rule of eq. 1."""
    v = np.asarray(v, dtype=np.float64)
    p = p0 + dt * np.concatenate([[0.0], np.cumsum(v[:-1])])
    return Reference(t=dt * np.arange(v.size), p=p, v=v)


@dataclass(frozen=True)
class RampProfile:
    """Piecewise-constant target speeds reached with bounded acceleration.

    ``v0``: initial speed [m/s]; ``waypoints``: ``(t_start [s], target [m/s], rate [m/s^2])``: from
    ``t_start`` on, the speed moves toward ``target`` at ``rate``.  The paper's simulation profile is
    ``v0=20, waypoints=((5, 25, 1), (25, 20, 1))`` (20 -> 25 -> 20 m/s at 1 m/s^2).
    """

    v0: float
    waypoints: tuple[tuple[float, float, float], ...]

    def velocities(self, dt: float, steps: int) -> np.ndarray:
        """The speed at ``t = k dt`` for k = 0..steps: shape (steps+1,) [m/s]."""
        v = np.empty(steps + 1)
        v[0] = self.v0
        target, rate = self.v0, 0.0
        pending = sorted(self.waypoints)
        for k in range(steps):
            while pending and pending[0][0] <= k * dt + 1e-9:
                _, target, rate = pending.pop(0)
            v[k + 1] = v[k] + np.clip(target - v[k], -rate * dt, rate * dt)
        return v


@dataclass(frozen=True)
class SinusoidProfile:
    """``v(t) = v0 + amplitude sin(2 pi (t - start) / period)`` for ``t >= start``, ``v0`` before [m/s]."""

    v0: float
    amplitude: float
    period: float
    start: float = 0.0

    def velocities(self, dt: float, steps: int) -> np.ndarray:
        """The speed at ``t = k dt`` for k = 0..steps: shape (steps+1,) [m/s]."""
        t = dt * np.arange(steps + 1)
        phase = np.clip(t - self.start, 0.0, None)
        return self.v0 + self.amplitude * np.sin(2.0 * np.pi * phase / self.period)


Profile = RampProfile | SinusoidProfile
