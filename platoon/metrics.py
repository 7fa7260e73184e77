"""The paper's measures: per-vehicle RMSE over time with 95% confidence intervals over trials, collisions
and the minimum gap, plus the RMS jerk ``(u(k) - u(k-1)) / dt`` [m/s^3] as a comfort measure.

A collision is a gap ``p_{i-1} - p_i <= 0`` to the predecessor (vehicle 1's predecessor is the reference,
counted like a vehicle).  ``collisions`` counts (trial, vehicle) pairs that collide at least once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy import stats

from platoon.model import gaps
from platoon.simulator import Rollout

if TYPE_CHECKING:
    from platoon.controllers.neural import CertifiedClaim


@dataclass(frozen=True)
class Metrics:
    """One controller's results; per-vehicle arrays have shape (N,).

    ``rmse_spacing`` [m] / ``rmse_velocity`` [m/s]: mean over trials of each trial's RMSE over time of
    x_i's components; ``rms_jerk`` [m/s^3]: mean over trials of each trial's RMS over time of the jerk
    ``(u_i(k) - u_i(k-1)) / dt`` of the applied acceleration (eq. 3), k = 1..K-1 (NaN when K < 2);
    ``*_mean``: the mean over vehicles (a scalar; its CI is over the trials' vehicle means);
    ``*_ci95``: the 95% confidence half-widths (Student t, NaN for one trial);
    ``collisions``: colliding (trial, vehicle) pairs; ``min_gap`` [m]: over trials, time and vehicles.
    """

    rmse_spacing: np.ndarray
    rmse_spacing_ci95: np.ndarray
    rmse_velocity: np.ndarray
    rmse_velocity_ci95: np.ndarray
    rms_jerk: np.ndarray
    rms_jerk_ci95: np.ndarray
    rmse_spacing_mean: float
    rmse_spacing_mean_ci95: float
    rmse_velocity_mean: float
    rmse_velocity_mean_ci95: float
    rms_jerk_mean: float
    rms_jerk_mean_ci95: float
    collisions: int
    collisions_per_vehicle: np.ndarray
    min_gap: float
    min_gap_per_vehicle: np.ndarray
    trials: int
    wall_seconds: float

    def to_json(self) -> dict[str, object]:
        """Plain JSON values (NaN becomes ``None``)."""
        return {
            "rmse_spacing": _vec(self.rmse_spacing),
            "rmse_spacing_ci95": _vec(self.rmse_spacing_ci95),
            "rmse_velocity": _vec(self.rmse_velocity),
            "rmse_velocity_ci95": _vec(self.rmse_velocity_ci95),
            "rms_jerk": _vec(self.rms_jerk),
            "rms_jerk_ci95": _vec(self.rms_jerk_ci95),
            "rmse_spacing_mean": _num(self.rmse_spacing_mean),
            "rmse_spacing_mean_ci95": _num(self.rmse_spacing_mean_ci95),
            "rmse_velocity_mean": _num(self.rmse_velocity_mean),
            "rmse_velocity_mean_ci95": _num(self.rmse_velocity_mean_ci95),
            "rms_jerk_mean": _num(self.rms_jerk_mean),
            "rms_jerk_mean_ci95": _num(self.rms_jerk_mean_ci95),
            "collisions": self.collisions,
            "collisions_per_vehicle": [int(c) for c in self.collisions_per_vehicle],
            "min_gap": float(self.min_gap),
            "min_gap_per_vehicle": _vec(self.min_gap_per_vehicle),
            "trials": self.trials,
            "wall_seconds": self.wall_seconds,
        }


def _num(x: float) -> float | None:
    """A JSON number, ``None`` for NaN or infinity."""
    return float(x) if np.isfinite(x) else None


def _vec(a: np.ndarray) -> list[float | None]:
    return [_num(x) for x in a]


def rmse_over_time(err: np.ndarray) -> np.ndarray:
    """Root mean square over the time axis: (trials, K+1, N) -> (trials, N)."""
    return np.sqrt(np.mean(np.square(err), axis=1))


def rms_jerk_over_time(u: np.ndarray, dt: float) -> np.ndarray:
    """RMS over time of the jerk ``(u(k) - u(k-1)) / dt`` [m/s^3]: u (trials, K, N) [m/s^2] -> (trials, N).

    The K - 1 differences within the run are used (the acceleration before the start is not known);
    with K < 2 the result is NaN.
    """
    if u.shape[1] < 2:
        return np.full((u.shape[0], u.shape[2]), np.nan)
    return rmse_over_time(np.diff(u, axis=1) / dt)


def mean_ci95(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean over trials (axis 0) and the 95% confidence half-width ``t_{0.975, n-1} s / sqrt(n)``."""
    n = values.shape[0]
    mean = values.mean(axis=0)
    if n < 2:
        return mean, np.full(mean.shape, np.nan)
    half = stats.t.ppf(0.975, n - 1) * values.std(axis=0, ddof=1) / np.sqrt(n)
    return mean, half


def _summarise(per_trial: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(trials, N) values -> per-vehicle mean and CI (N,), then the vehicle mean's mean and CI (scalars)."""
    mean, half = mean_ci95(per_trial)
    vmean, vhalf = mean_ci95(per_trial.mean(axis=1))
    return mean, half, float(vmean), float(vhalf)


def evaluate_rollout(rollout: Rollout) -> Metrics:
    """The measures of one rollout."""
    err = rollout.errors()
    rs, rs_ci, rs_m, rs_m_ci = _summarise(rmse_over_time(err[..., 0]))
    rv, rv_ci, rv_m, rv_m_ci = _summarise(rmse_over_time(err[..., 1]))
    rj, rj_ci, rj_m, rj_m_ci = _summarise(rms_jerk_over_time(rollout.u, rollout.scenario.dt))
    g = gaps(rollout.reference.p, rollout.p)  # (trials, K+1, N)
    collided = (g <= 0.0).any(axis=1)  # (trials, N)
    return Metrics(
        rmse_spacing=rs, rmse_spacing_ci95=rs_ci, rmse_velocity=rv, rmse_velocity_ci95=rv_ci,
        rms_jerk=rj, rms_jerk_ci95=rj_ci, rmse_spacing_mean=rs_m, rmse_spacing_mean_ci95=rs_m_ci,
        rmse_velocity_mean=rv_m, rmse_velocity_mean_ci95=rv_m_ci, rms_jerk_mean=rj_m, rms_jerk_mean_ci95=rj_m_ci,
        collisions=int(collided.sum()), collisions_per_vehicle=collided.sum(axis=0),
        min_gap=float(g.min()), min_gap_per_vehicle=g.min(axis=(0, 1)), trials=rollout.trials,
        wall_seconds=rollout.wall_seconds,
    )


@dataclass(frozen=True)
class ClaimCoverage:
    """How much of a run a certificate's claim covers.

    ``vehicles``: the certificate's N_c; ``vehicles_match``: N_c equals the run's N; ``dt_match``: the
    same step; ``verified``: the certificate's ``metadata.verified``; ``outside_share``: the share of
    (trial, step, vehicle) true error states x_i(k), k = 0..K, outside vehicle i's box (vehicles beyond
    N_c are held to vehicle N_c's box); ``outside_share_per_vehicle``: (N,) the same per vehicle;
    ``outside_any_share``: the share of (trial, step) at which at least one vehicle is outside.
    """

    vehicles: int
    vehicles_match: bool
    dt_match: bool
    verified: bool | None
    outside_share: float
    outside_share_per_vehicle: np.ndarray
    outside_any_share: float

    def warning(self, name: str, run_vehicles: int) -> str | None:
        """A one-line warning when the certificate is marked unverified, the run has another N or leaves
        the box, else ``None``.

        (A dt mismatch is warned about when the controller is reset.)
        """
        parts = []
        if self.verified is False:
            parts.append("its metadata says it is not verified")
        if not self.vehicles_match:
            parts.append(f"the certificate is for N = {self.vehicles}, the run has N = {run_vehicles}")
        if self.outside_share > 0.0:
            parts.append(f"{100.0 * self.outside_share:.3g}% of (vehicle, step) states lie outside its box")
        if not parts:
            return None
        return f"{name}: its certificate's claim does not cover this run: {'; '.join(parts)}"

    def to_json(self) -> dict[str, object]:
        """Plain JSON values."""
        return {
            "vehicles": self.vehicles, "vehicles_match": self.vehicles_match, "dt_match": self.dt_match,
            "verified": self.verified, "outside_region_share": self.outside_share,
            "outside_region_share_per_vehicle": _vec(self.outside_share_per_vehicle),
            "outside_region_any_vehicle_share": self.outside_any_share,
        }


def claim_coverage(rollout: Rollout, claim: CertifiedClaim) -> ClaimCoverage:
    """Where the rollout's true error states (eq. 2) lie with respect to the certificate's box."""
    x = rollout.errors()  # (trials, K+1, N, 2)
    lower, upper = claim.vehicle_box(rollout.scenario.vehicles)  # (N, 2) each
    outside = ((x < lower) | (x > upper)).any(axis=-1)  # (trials, K+1, N)
    return ClaimCoverage(
        vehicles=claim.vehicles, vehicles_match=claim.vehicles == rollout.scenario.vehicles,
        dt_match=abs(claim.dt - rollout.scenario.dt) <= 1e-12, verified=claim.verified,
        outside_share=float(outside.mean()), outside_share_per_vehicle=outside.mean(axis=(0, 1)),
        outside_any_share=float(outside.any(axis=-1).mean()),
    )
