"""The paper's finding at N = 100: linear feedback collides far down the platoon, DMPC does not."""

from __future__ import annotations

import numpy as np
import pytest

from platoon.controllers.dmpc import DMPC
from platoon.controllers.linear import LinearFeedback
from platoon.metrics import evaluate_rollout
from platoon.scenarios import get_scenario
from platoon.simulator import simulate


@pytest.mark.slow
def test_linear_collides_far_down_the_platoon_dmpc_does_not() -> None:
    scen = get_scenario("paper-100")
    linear = evaluate_rollout(simulate(scen, LinearFeedback(), trials=2, seed=0))
    dmpc = evaluate_rollout(simulate(scen, DMPC(), trials=2, seed=0))
    collided = np.nonzero(linear.collisions_per_vehicle)[0] + 1
    assert linear.collisions > 0 and collided.min() > 10, "linear feedback collides, far down the platoon"
    assert not linear.collisions_per_vehicle[:10].any()
    assert dmpc.collisions == 0 and dmpc.min_gap > 0.5 * scen.headway
    # errors propagate down the linear platoon and stay small under DMPC
    assert linear.rmse_spacing[-1] > 100 * linear.rmse_spacing[0]
    assert dmpc.rmse_spacing.max() < 1.0
