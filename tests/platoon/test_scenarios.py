"""platoon.scenarios and platoon.profiles: the paper's settings and the reference profiles."""

from __future__ import annotations

import numpy as np
import pytest

from platoon.profiles import RampProfile, SinusoidProfile, reference_from_velocities
from platoon.scenarios import SCENARIOS, UnknownScenarioError, get_scenario


def test_required_names() -> None:
    assert {"paper-100", "hardware-5", "braking", "sinusoid"} <= set(SCENARIOS)


def test_paper_100_is_the_paper_setting() -> None:
    s = get_scenario("paper-100")
    assert (s.vehicles, s.headway, s.tau_range, s.trials) == (100, 5.0, (0.2, 0.8), 10)
    ref = s.reference()
    assert ref.v[0] == 20.0 and ref.v.max() == pytest.approx(25.0) and ref.v[-1] == pytest.approx(20.0)
    assert np.abs(ref.a).max() == pytest.approx(1.0)
    tau = s.taus(3)
    assert tau.shape == (100,) and tau.min() >= 0.2 and tau.max() <= 0.8
    np.testing.assert_array_equal(tau, s.taus(3))
    assert not np.array_equal(tau, s.taus(4))


def test_hardware_5_is_aggressive_and_stops() -> None:
    s = get_scenario("hardware-5")
    assert (s.vehicles, s.headway) == (5, 0.75)
    np.testing.assert_array_equal(s.taus(0), np.full(5, 0.3))
    ref = s.reference()
    assert 3.5 <= ref.v.max() <= 4.0 + 1e-9
    assert ref.v[-1] == 0.0 and ref.v[int(29.0 / s.dt)] > 3.0


def test_unknown_scenario_message_lists_names() -> None:
    with pytest.raises(UnknownScenarioError) as err:
        get_scenario("paper-1000")
    assert "paper-100" in str(err.value) and "\n" not in str(err.value)


def test_overrides() -> None:
    s = get_scenario("sinusoid").with_overrides(vehicles=3, duration=2.0, noise_scale=0.0)
    assert (s.vehicles, s.steps) == (3, 20)
    assert not s.noise.stds.any()


def test_ramp_profile_rate_and_targets() -> None:
    v = RampProfile(v0=0.0, waypoints=((0.0, 2.0, 1.0), (5.0, 1.0, 2.0))).velocities(0.1, 100)
    assert np.abs(np.diff(v)).max() <= 0.2 + 1e-12
    assert v[30] == pytest.approx(2.0) and v[-1] == pytest.approx(1.0)


def test_reference_integrates_like_eq1() -> None:
    v = SinusoidProfile(v0=10.0, amplitude=1.0, period=4.0).velocities(0.1, 50)
    ref = reference_from_velocities(v, 0.1)
    np.testing.assert_allclose(np.diff(ref.p), 0.1 * v[:-1], atol=1e-12)
    assert ref.a.shape == (50,)
