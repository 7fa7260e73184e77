"""trainer.perf_guide measures what `python -m platoon evaluate` measures (issue 31)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from platoon.controllers.linear import LinearFeedback
from platoon.metrics import evaluate_rollout
from platoon.scenarios import get_scenario
from platoon.simulator import simulate, trial_noise
from trainer.learning.guide import GuideEpisodes
from trainer.model.linear_init import controller_layers
from trainer.model.models import ControllerNet
from trainer.perf_guide import PerfTarget, perf_loss, scenario_episodes, train_for_performance


def _pi(gains: tuple[float, float], bias: bool = True) -> ControllerNet:
    pi = ControllerNet(8, 0.1, bias, 5.0)
    pi.set_weights(controller_layers(gains, 8, 0.1))
    return pi


def test_the_loss_measures_the_tables_rmse_and_jerk() -> None:
    # the same scenario, fleet and noise in both simulators: the platoon's (numpy) and the guide's (torch)
    scen = get_scenario("paper-100").with_overrides(vehicles=6, duration=12.0)
    m = evaluate_rollout(simulate(scen, LinearFeedback((1.2, 8.0), bounds=(-5.0, 5.0)), trials=2, seed=3))
    K, N = scen.steps, scen.vehicles
    episodes = GuideEpisodes(leader_v=np.broadcast_to(scen.reference().v, (2, K + 1)).copy(),
                             tau=np.broadcast_to(scen.taus(3), (2, N)).copy(),
                             noise=np.stack([trial_noise(scen, 3, j) for j in range(2)]), x0=np.zeros((2, N, 2)))
    with torch.no_grad():
        terms = perf_loss(_pi((1.2, 8.0)), episodes, scen, PerfTarget())
    assert float(terms.rmse) == pytest.approx(m.rmse_spacing_mean, rel=1e-9)
    assert float(terms.jerk) == pytest.approx(m.rms_jerk_mean, rel=1e-9)
    assert float(terms.safety) == 0.0


def test_scenario_episodes_have_the_scenarios_leader_fleet_and_noise_levels() -> None:
    scen = get_scenario("paper-100").with_overrides(vehicles=50, duration=20.0)
    ep = scenario_episodes(scen, 3, noise_seed=7)
    assert ep.noise.shape == (3, scen.steps, 50, 4) and ep.tau.shape == (3, 50)
    np.testing.assert_array_equal(ep.leader_v[2], scen.reference().v)
    np.testing.assert_array_equal(ep.tau[1], scen.taus(0))
    np.testing.assert_allclose(ep.noise.reshape(-1, 4).std(axis=0), scen.noise.stds, rtol=0.03)


def test_a_jerk_over_budget_is_what_training_lowers() -> None:
    # from the stiff (1.6, 10) (jerk about 40 m/s^3 at N = 100; here N = 20) with a budget of 5: the jerk falls
    scen = get_scenario("paper-100").with_overrides(vehicles=20, duration=15.0)
    torch.manual_seed(0)
    history = train_for_performance(_pi((1.6, 10.0)), scen, PerfTarget(jerk_budget=5.0, w_jerk=0.05), steps=8,
                                    lr=5e-3, episodes=1)
    assert history[-1]["jerk"] < history[0]["jerk"] - 0.5
