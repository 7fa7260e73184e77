"""The paper's measures: per-vehicle RMSE over time with 95% confidence intervals over trials, collisions
and the minimum gap.

A collision is a gap ``p_{i-1} - p_i <= 0`` to the predecessor (vehicle 1's predecessor is the reference,
counted like a vehicle).  ``collisions`` counts (trial, vehicle) pairs that collide at least once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

from platoon.model import gaps
from platoon.simulator import Rollout


@dataclass(frozen=True)
class Metrics:
    """One controller's results; per-vehicle arrays have shape (N,).

    ``rmse_spacing`` [m] / ``rmse_velocity`` [m/s]: mean over trials of each trial's RMSE over time of
    x_i's components; ``*_ci95``: the 95% confidence half-widths (Student t, NaN for one trial);
    ``collisions``: colliding (trial, vehicle) pairs; ``min_gap`` [m]: over trials, time and vehicles.
    """

    rmse_spacing: np.ndarray
    rmse_spacing_ci95: np.ndarray
    rmse_velocity: np.ndarray
    rmse_velocity_ci95: np.ndarray
    collisions: int
    collisions_per_vehicle: np.ndarray
    min_gap: float
    min_gap_per_vehicle: np.ndarray
    trials: int
    wall_seconds: float

    def to_json(self) -> dict[str, object]:
        """Plain JSON values (NaN becomes ``None``)."""
        def vec(a: np.ndarray) -> list[float | None]:
            return [None if not np.isfinite(x) else float(x) for x in a]

        return {
            "rmse_spacing": vec(self.rmse_spacing),
            "rmse_spacing_ci95": vec(self.rmse_spacing_ci95),
            "rmse_velocity": vec(self.rmse_velocity),
            "rmse_velocity_ci95": vec(self.rmse_velocity_ci95),
            "collisions": self.collisions,
            "collisions_per_vehicle": [int(c) for c in self.collisions_per_vehicle],
            "min_gap": float(self.min_gap),
            "min_gap_per_vehicle": vec(self.min_gap_per_vehicle),
            "trials": self.trials,
            "wall_seconds": self.wall_seconds,
        }


def rmse_over_time(err: np.ndarray) -> np.ndarray:
    """Root mean square over the time axis: (trials, K+1, N) -> (trials, N)."""
    return np.sqrt(np.mean(np.square(err), axis=1))


def mean_ci95(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean over trials (axis 0) and the 95% confidence half-width ``t_{0.975, n-1} s / sqrt(n)``."""
    n = values.shape[0]
    mean = values.mean(axis=0)
    if n < 2:
        return mean, np.full(mean.shape, np.nan)
    half = stats.t.ppf(0.975, n - 1) * values.std(axis=0, ddof=1) / np.sqrt(n)
    return mean, half


def evaluate_rollout(rollout: Rollout) -> Metrics:
    """The measures of one rollout."""
    err = rollout.errors()
    rs, rs_ci = mean_ci95(rmse_over_time(err[..., 0]))
    rv, rv_ci = mean_ci95(rmse_over_time(err[..., 1]))
    g = gaps(rollout.reference.p, rollout.p)  # (trials, K+1, N)
    collided = (g <= 0.0).any(axis=1)  # (trials, N)
    return Metrics(
        rmse_spacing=rs, rmse_spacing_ci95=rs_ci, rmse_velocity=rv, rmse_velocity_ci95=rv_ci,
        collisions=int(collided.sum()), collisions_per_vehicle=collided.sum(axis=0),
        min_gap=float(g.min()), min_gap_per_vehicle=g.min(axis=(0, 1)), trials=rollout.trials,
        wall_seconds=rollout.wall_seconds,
    )
