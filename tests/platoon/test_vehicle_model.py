"""platoon.model: eq. 1, eq. 3 and the error state against eq. 5 and closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from platoon.model import PlatoonModel, accel_from_v_des, error_state, gaps, v_des_from_accel
from verifier.compiled.linear import platoon_matrices


def test_step_is_eq1() -> None:
    tau, dt = np.array([0.2, 0.5]), 0.1
    model = PlatoonModel(tau=tau, dt=dt, headway=5.0)
    p, v, w = np.array([1.0, -4.0]), np.array([20.0, 21.0]), np.array([22.0, 19.0])
    p1, v1 = model.step(p, v, w)
    for i in range(2):
        A = np.array([[1.0, dt], [0.0, 1.0 - dt / tau[i]]])
        b = np.array([0.0, dt / tau[i]])
        np.testing.assert_allclose([p1[i], v1[i]], A @ [p[i], v[i]] + b * w[i], rtol=0, atol=1e-12)


def test_change_of_variable_roundtrip() -> None:
    rng = np.random.default_rng(1)
    v, u, tau = rng.normal(20, 2, 7), rng.normal(0, 1, 7), rng.uniform(0.2, 0.8, 7)
    np.testing.assert_allclose(accel_from_v_des(v, v_des_from_accel(v, u, tau), tau), u, atol=1e-12)


@pytest.mark.parametrize("N", [1, 2, 6])
def test_heterogeneous_model_reproduces_eq5(N: int) -> None:
    """With v_des = v + tau u and a constant-speed reference, x(k+1) = A_bar x(k) + B_bar u(k) exactly."""
    rng = np.random.default_rng(N)
    dt, d = 0.1, 5.0
    model = PlatoonModel(tau=rng.uniform(0.2, 0.8, N), dt=dt, headway=d)
    A_bar, B_bar = platoon_matrices(N, dt)
    p_ref, v_ref = 100.0, 20.0
    p = p_ref - d * np.arange(1, N + 1) + rng.normal(0, 1, N)
    v = v_ref + rng.normal(0, 1, N)
    for _ in range(20):
        x = error_state(p_ref, v_ref, p, v, d).reshape(-1)
        u = rng.normal(0, 2, N)
        p, v = model.step(p, v, v_des_from_accel(v, u, model.tau))
        p_ref += dt * v_ref
        x_next = error_state(p_ref, v_ref, p, v, d).reshape(-1)
        np.testing.assert_allclose(x_next, A_bar @ x + B_bar @ u, rtol=0, atol=1e-10)


def test_single_vehicle_step_response_is_analytic() -> None:
    """A step of v_des from v0 to v1: v(k) = v1 + (v0 - v1) r^k, r = 1 - dt/tau, p by summation."""
    tau, dt, v0, v1 = 0.4, 0.1, 2.0, 5.0
    model = PlatoonModel(tau=np.array([tau]), dt=dt, headway=1.0)
    p, v = np.zeros(1), np.array([v0])
    r = 1.0 - dt / tau
    for k in range(1, 60):
        p, v = model.step(p, v, np.array([v1]))
        np.testing.assert_allclose(v[0], v1 + (v0 - v1) * r**k, rtol=0, atol=1e-12)
        np.testing.assert_allclose(p[0], dt * (k * v1 + (v0 - v1) * (1 - r**k) / (1 - r)), rtol=0, atol=1e-10)


def test_error_state_and_gaps_shapes() -> None:
    p = np.array([[-5.0, -10.0, -16.0]])
    v = np.array([[20.0, 19.0, 21.0]])
    x = error_state(np.array([0.0]), np.array([20.0]), p, v, 5.0)
    assert x.shape == (1, 3, 2)
    np.testing.assert_allclose(x[0], [[0.0, 0.0], [0.0, 1.0], [1.0, -2.0]])
    np.testing.assert_allclose(gaps(np.array([0.0]), p), [[5.0, 5.0, 6.0]])


def test_rejects_bad_tau() -> None:
    with pytest.raises(ValueError, match="positive"):
        PlatoonModel(tau=np.array([0.3, 0.0]), dt=0.1, headway=1.0)
