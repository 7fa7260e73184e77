"""platoon.plots: what the trajectory figure draws and the one spacing-error axis of a study."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

import platoon.evaluate as evaluate
from platoon.controllers.dmpc import DMPC
from platoon.controllers.dmpc_qp import DMPCWeights
from platoon.controllers.linear import LinearFeedback
from platoon.model import gaps
from platoon.plots import drawn_until_collision, spacing_error_limits
from platoon.scenarios import get_scenario


def test_drawn_until_collision() -> None:
    g = np.array([[1.0, 1.0], [0.5, 1.0], [-0.1, 1.0], [0.3, 1.0], [-0.2, 0.0]])  # (K+1=5, N=2)
    np.testing.assert_array_equal(drawn_until_collision(g), [[1, 1], [1, 1], [1, 1], [0, 1], [0, 1]])


def test_one_spacing_axis_holds_every_drawn_sample_and_the_collision_line() -> None:
    scen = get_scenario("paper-100").with_overrides(vehicles=40, duration=40.0)
    result = evaluate.run_study(scen, [LinearFeedback(), DMPC(DMPCWeights(horizon=10))], trials=1)
    lo, hi = spacing_error_limits(result.rollouts.values())
    assert result.metrics["linear"].collisions > 0, "the linear platoon must collide for this test to mean something"
    assert lo < -scen.headway
    for r in result.rollouts.values():
        g = gaps(r.reference.p, r.p[0])
        for n in range(scen.vehicles):  # each vehicle up to its first collision, by a plain loop
            hit = np.nonzero(g[:, n] <= 0.0)[0]
            e = g[: (hit[0] + 1 if hit.size else None), n] - scen.headway
            assert lo <= e.min() and e.max() <= hi
    e_all = np.concatenate([gaps(r.reference.p, r.p[0]).ravel() for r in result.rollouts.values()])
    assert hi < e_all.max() - scen.headway, "samples after a collision are not drawn, so the axis ignores them"


@pytest.mark.slow
def test_write_outputs_gives_every_controller_the_same_axis(tmp_path: Path,
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    scen = get_scenario("hardware-5").with_overrides(vehicles=3, duration=10.0)
    result = evaluate.run_study(scen, [LinearFeedback(), DMPC(DMPCWeights(horizon=10))], trials=2)
    seen: list[tuple[float, float] | None] = []
    real = evaluate.plot_trajectories

    def spy(rollout, path, trial=0, spacing_limits=None):  # noqa: ANN001, ANN202
        seen.append(spacing_limits)
        return real(rollout, path, trial=trial, spacing_limits=spacing_limits)

    monkeypatch.setattr(evaluate, "plot_trajectories", spy)
    paths = evaluate.write_outputs(result, tmp_path)
    assert len(seen) == 2 and seen[0] == seen[1] == spacing_error_limits(result.rollouts.values())
    assert all(p.stat().st_size > 1000 for p in paths)


@pytest.mark.slow
def test_one_step_run_plots_without_numpy_warnings(tmp_path: Path) -> None:
    """One step: no jerk (NaN) and no CI; the figures are still written, with no RuntimeWarning."""
    scen = get_scenario("hardware-5").with_overrides(vehicles=2, duration=0.1)
    result = evaluate.run_study(scen, [LinearFeedback()], trials=1)
    assert np.isnan(result.metrics["linear"].rms_jerk).all()
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        paths = evaluate.write_outputs(result, tmp_path)
    assert all(p.stat().st_size > 1000 for p in paths)
