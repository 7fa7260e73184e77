"""platoon.metrics: RMSE, confidence intervals, collisions and the minimum gap on hand-made rollouts."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy import stats

from platoon.metrics import evaluate_rollout, mean_ci95, rms_jerk_over_time, rmse_over_time
from platoon.profiles import reference_from_velocities
from platoon.scenarios import get_scenario
from platoon.simulator import Rollout


def test_rmse_over_time() -> None:
    err = np.array([[[3.0], [4.0]], [[0.0], [0.0]]])  # (trials=2, K+1=2, N=1)
    np.testing.assert_allclose(rmse_over_time(err), [[np.sqrt(12.5)], [0.0]])


def test_mean_ci95_closed_form() -> None:
    mean, half = mean_ci95(np.array([[1.0, 5.0], [3.0, 5.0]]))
    np.testing.assert_allclose(mean, [2.0, 5.0])
    np.testing.assert_allclose(half, [stats.t.ppf(0.975, 1) * np.sqrt(2) / np.sqrt(2), 0.0])
    _, half1 = mean_ci95(np.array([[1.0, 2.0]]))
    assert np.isnan(half1).all()


def _rollout(p: np.ndarray, v: np.ndarray, u: np.ndarray | None = None) -> Rollout:
    """A rollout of N vehicles (d = 1 m, dt = 0.1 s) behind a reference at rest at p = 0."""
    trials, steps, N = p.shape
    scen = dataclasses.replace(get_scenario("hardware-5"), vehicles=N, headway=1.0)
    ref = reference_from_velocities(np.zeros(steps), 0.1)
    return Rollout(scenario=scen, controller="x", seed=0, tau=np.full(N, 0.3), reference=ref, p=p, v=v,
                   u=np.zeros((trials, steps - 1, N)) if u is None else u, wall_seconds=0.0)


def test_collisions_and_min_gap() -> None:
    p = np.array([
        [[-1.0, -2.0], [-1.0, -1.5], [-1.0, -0.9]],   # trial 0: vehicle 2 passes vehicle 1 at the end
        [[-1.0, -2.0], [0.0, -2.0], [-1.0, -2.0]],    # trial 1: vehicle 1 touches the reference (gap 0)
    ])
    m = evaluate_rollout(_rollout(p, np.zeros_like(p)))
    assert m.collisions == 2
    np.testing.assert_array_equal(m.collisions_per_vehicle, [1, 1])
    assert m.min_gap == pytest.approx(-0.1)
    np.testing.assert_allclose(m.min_gap_per_vehicle, [0.0, -0.1])
    data = m.to_json()
    assert data["collisions"] == 2 and len(data["rmse_spacing"]) == 2 and data["trials"] == 2


def test_json_maps_nan_to_none() -> None:
    p = np.array([[[-1.0], [-1.0]]])
    data = evaluate_rollout(_rollout(p, np.zeros_like(p))).to_json()
    assert data["rmse_spacing_ci95"] == [None] and data["rmse_spacing"] == [0.0]
    assert data["rms_jerk"] == [None] and data["rmse_spacing_mean_ci95"] is None


def test_rms_jerk_closed_form() -> None:
    """u alternating +-a every step has jerk +-2a/dt at each of the K-1 differences; a ramp has a/dt."""
    dt, a, K = 0.1, 0.3, 6
    alt = a * (-1.0) ** np.arange(K)
    ramp = a * np.arange(K)
    u = np.stack([np.stack([alt, ramp], axis=-1), np.stack([ramp, ramp], axis=-1)])  # (2, K, 2)
    np.testing.assert_allclose(rms_jerk_over_time(u, dt), [[2 * a / dt, a / dt], [a / dt, a / dt]])
    assert np.isnan(rms_jerk_over_time(u[:, :1], dt)).all()
    p = np.zeros((2, K + 1, 2)) - np.array([1.0, 2.0])
    m = evaluate_rollout(_rollout(p, np.zeros_like(p), u=u))
    np.testing.assert_allclose(m.rms_jerk, [1.5 * a / dt, a / dt])
    # the mean over vehicles, and its CI over the trials' vehicle means (1.5 a/dt and a/dt)
    assert m.rms_jerk_mean == pytest.approx(1.25 * a / dt)
    trial_means = np.array([1.5 * a / dt, a / dt])
    half = stats.t.ppf(0.975, 1) * trial_means.std(ddof=1) / np.sqrt(2)
    assert m.rms_jerk_mean_ci95 == pytest.approx(half)
    data = m.to_json()
    assert data["rms_jerk_mean"] == pytest.approx(1.25 * a / dt) and len(data["rms_jerk_ci95"]) == 2


def test_means_over_vehicles_match_per_vehicle_values() -> None:
    rng = np.random.default_rng(3)
    p = -np.arange(1.0, 4.0) + 0.2 * rng.standard_normal((4, 9, 3))
    m = evaluate_rollout(_rollout(p, 0.1 * rng.standard_normal(p.shape), u=rng.standard_normal((4, 8, 3))))
    assert m.rmse_spacing_mean == pytest.approx(m.rmse_spacing.mean())
    assert m.rmse_velocity_mean == pytest.approx(m.rmse_velocity.mean())
    assert m.rms_jerk_mean == pytest.approx(m.rms_jerk.mean())
    assert m.rmse_spacing_mean_ci95 > 0.0 and m.rms_jerk_mean_ci95 > 0.0
