"""platoon.simulator: closed forms (equilibrium, step response) and determinism per seed."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from platoon.controllers.dmpc import DMPC
from platoon.controllers.dmpc_qp import DMPCWeights
from platoon.controllers.linear import PAPER_GAINS, LinearFeedback
from platoon.controllers.neural import NeuralController
from platoon.profiles import RampProfile
from platoon.scenarios import Noise, get_scenario
from platoon.simulator import simulate


def _quiet(name: str, **changes: object):  # noqa: ANN202 - a Scenario
    return dataclasses.replace(get_scenario(name), noise=Noise(), **changes)


@pytest.mark.parametrize("kind", ["linear", "dmpc", "neural"])
def test_constant_speed_without_noise_keeps_errors_zero(kind: str, linear_certificate: Path) -> None:
    scen = _quiet("paper-100", vehicles=6, duration=5.0, profile=RampProfile(v0=20.0, waypoints=()))
    ctrl = {"linear": LinearFeedback, "dmpc": lambda: DMPC(DMPCWeights(horizon=10)),
            "neural": lambda: NeuralController.from_certificate(linear_certificate)}[kind]()
    rollout = simulate(scen, ctrl, trials=2, seed=0)
    np.testing.assert_allclose(rollout.errors(), 0.0, atol=1e-9)
    np.testing.assert_allclose(rollout.u, 0.0, atol=1e-9)


def test_single_vehicle_step_response_matches_closed_loop() -> None:
    """A reference speed step of D at k0 gives x(k0+1) = (0, D), then x(k+1) = M x(k) (double integrator)."""
    dt, D, k0 = 0.1, 1.5, 10
    scen = _quiet("hardware-5", vehicles=1, duration=6.0,
                  profile=RampProfile(v0=2.0, waypoints=((k0 * dt, 2.0 + D, D / dt),)))
    rollout = simulate(scen, LinearFeedback(), trials=1, seed=0)
    x = rollout.errors()[0, :, 0, :]
    np.testing.assert_allclose(x[: k0 + 1], 0.0, atol=1e-12)
    k1, k2 = PAPER_GAINS
    M = np.array([[1.0, dt], [-dt * k1, 1.0 - dt * k2]])
    expected = np.array([0.0, D])
    for k in range(k0 + 1, scen.steps + 1):
        np.testing.assert_allclose(x[k], expected, rtol=0, atol=1e-10)
        expected = M @ expected


def test_deterministic_per_seed() -> None:
    scen = get_scenario("sinusoid").with_overrides(vehicles=4, duration=3.0)
    a = simulate(scen, DMPC(DMPCWeights(horizon=8)), trials=2, seed=7)
    b = simulate(scen, DMPC(DMPCWeights(horizon=8)), trials=2, seed=7)
    c = simulate(scen, DMPC(DMPCWeights(horizon=8)), trials=2, seed=8)
    np.testing.assert_array_equal(a.p, b.p)
    np.testing.assert_array_equal(a.v, b.v)
    assert not np.array_equal(a.p, c.p)
    assert not np.array_equal(a.p[0], a.p[1]), "trials must see different noise"


def test_controllers_share_fleet_and_noise() -> None:
    """Common random numbers: trial j's noise does not depend on the controller or the trial count."""
    scen = get_scenario("sinusoid").with_overrides(vehicles=3, duration=2.0)
    one = simulate(scen, LinearFeedback(), trials=1, seed=5)
    three = simulate(scen, LinearFeedback(), trials=3, seed=5)
    np.testing.assert_array_equal(one.p[0], three.p[0])
    np.testing.assert_array_equal(one.tau, three.tau)


def test_shapes() -> None:
    scen = get_scenario("braking").with_overrides(vehicles=3, duration=1.0)
    r = simulate(scen, LinearFeedback(), trials=2, seed=0)
    assert r.p.shape == r.v.shape == (2, 11, 3) and r.u.shape == (2, 10, 3)
    assert r.errors().shape == (2, 11, 3, 2) and r.t.shape == (11,)


def test_rejects_zero_trials() -> None:
    with pytest.raises(ValueError, match="trials"):
        simulate(get_scenario("sinusoid"), LinearFeedback(), trials=0)
