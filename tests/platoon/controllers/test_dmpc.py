"""platoon.controllers.dmpc_qp / dmpc: the condensed QP against a CVXPY reference, and the plan bookkeeping.

The CVXPY version below is the reference formulation (not condensed: states are variables, eq. 1 is an
equality constraint); the package never imports CVXPY.
"""

from __future__ import annotations

import numpy as np
import pytest

from platoon.controllers.dmpc import DMPC, constant_speed_plan, shift_plan
from platoon.controllers.dmpc_qp import (
    DMPCWeights,
    SolveStats,
    condense,
    prediction_matrices,
    solve_qps,
    weighted_targets,
)
from platoon.model import PlatoonModel
from platoon.scenarios import get_scenario
from platoon.simulator import simulate

cp = pytest.importorskip("cvxpy")

DT = 0.1
ACCEL, SPEED = (-3.0, 2.0), (0.0, 30.0)


def cvxpy_plan(tau: float, weights: DMPCWeights, s0: np.ndarray, r_pred: np.ndarray, r_own: np.ndarray
               ) -> tuple[np.ndarray, float]:
    """The reference DMPC QP of one vehicle: ``(w (H,), optimal cost)``; targets (H, 2), s0 (2,)."""
    H = weights.horizon
    w = cp.Variable(H)
    s = cp.Variable((H + 1, 2))
    F, G, QT = (np.asarray(x) for x in (weights.pred, weights.own, weights.terminal))
    cons = [s[0] == s0, w >= SPEED[0], w <= SPEED[1]]
    cost = 0
    for k in range(H):
        cons += [s[k + 1, 0] == s[k, 0] + DT * s[k, 1],
                 s[k + 1, 1] == (1 - DT / tau) * s[k, 1] + DT / tau * w[k]]
        a = (w[k] - s[k, 1]) / tau
        cons += [a >= ACCEL[0], a <= ACCEL[1]]
        cost += F @ cp.square(s[k + 1] - r_pred[k]) + G @ cp.square(s[k + 1] - r_own[k])
        cost += weights.effort * a**2
    cost += QT @ cp.square(s[H] - r_pred[H - 1])
    prob = cp.Problem(cp.Minimize(cost), cons)
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11)
    assert prob.status == cp.OPTIMAL
    return np.asarray(w.value), float(prob.value)


def test_prediction_matrices_match_simulation() -> None:
    tau = np.array([0.2, 0.5, 0.8])
    H = 7
    Phi, Gamma = prediction_matrices(tau, DT, H)
    rng = np.random.default_rng(0)
    s0, w = rng.normal(size=(3, 2)), rng.normal(size=(3, H))
    model = PlatoonModel(tau=tau, dt=DT, headway=1.0)
    p, v = s0[:, 0], s0[:, 1]
    for k in range(H):
        p, v = model.step(p, v, w[:, k])
        S = np.einsum("nij,nj->ni", Phi, s0) + np.einsum("nij,nj->ni", Gamma, w)
        np.testing.assert_allclose(S[:, 2 * k : 2 * k + 2], np.stack([p, v], 1), atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["free", "accelerate", "brake_to_rest"])
def test_condensed_qp_matches_cvxpy(case: str) -> None:
    """Every vehicle's plan from the batched solve (screen + DAQP) equals the CVXPY optimum."""
    weights = DMPCWeights(horizon=12)
    tau = np.array([0.2, 0.45, 0.8])
    qp = condense(tau, DT, weights)
    rng = np.random.default_rng({"free": 0, "accelerate": 1, "brake_to_rest": 2}[case])
    H, trials = weights.horizon, 2
    v0 = {"free": 20.0, "accelerate": 20.0, "brake_to_rest": 1.0}[case]
    gap = {"free": 0.2, "accelerate": 8.0, "brake_to_rest": -6.0}[case]
    s0 = np.stack([np.zeros((trials, 3)), v0 + rng.normal(0, 0.2, (trials, 3))], axis=-1)
    k = DT * np.arange(1, H + 1)
    base = np.stack([v0 * k, np.full(H, v0)], axis=-1)
    r_pred = base + np.array([gap, 0.0]) + rng.normal(0, 0.1, (trials, 3, H, 2))
    r_own = base + rng.normal(0, 0.1, (trials, 3, H, 2))
    stats = SolveStats()
    w = solve_qps(qp, s0, weighted_targets(weights, r_pred, r_own), ACCEL, SPEED, stats)
    for t in range(trials):
        for n in range(3):
            w_ref, _ = cvxpy_plan(tau[n], weights, s0[t, n], r_pred[t, n], r_own[t, n])
            np.testing.assert_allclose(w[t, n], w_ref, rtol=0, atol=1e-5)
    assert stats.qps == 6 and stats.failures == 0
    assert (stats.daqp_calls == 0) == (case == "free")


def test_shift_and_constant_speed_plans() -> None:
    plan = constant_speed_plan(np.array([1.0]), np.array([2.0]), DT, 4)
    np.testing.assert_allclose(plan[0, :, 0], [1.2, 1.4, 1.6, 1.8])
    shifted = constant_speed_plan(np.array([1.2]), np.array([2.0]), DT, 4)
    np.testing.assert_allclose(shift_plan(plan, DT), shifted)


def test_dmpc_respects_limits_and_does_not_collide_when_braking() -> None:
    scen = get_scenario("braking").with_overrides(vehicles=4, duration=12.0)
    ctrl = DMPC(DMPCWeights(horizon=20))
    r = simulate(scen, ctrl, trials=1, seed=0)
    gaps = np.concatenate([r.reference.p[None, :, None], r.p[:, :, :-1]], axis=2) - r.p
    assert gaps.min() > 0.0
    assert ctrl.stats.daqp_calls > 0 and ctrl.stats.failures == 0
    assert len(ctrl.step_seconds) == scen.steps


def test_command_before_reset_is_an_error() -> None:
    with pytest.raises(RuntimeError, match="reset"):
        DMPC().command(None)  # type: ignore[arg-type]


def test_screen_gives_the_same_plans_as_daqp_everywhere() -> None:
    """The batched unconstrained screen is exact: sending every QP to DAQP changes nothing."""
    scen = get_scenario("braking").with_overrides(vehicles=3, duration=12.0)
    fast, slow = DMPC(DMPCWeights(horizon=15)), DMPC(DMPCWeights(horizon=15), screen=False)
    a = simulate(scen, fast, trials=2, seed=1)
    b = simulate(scen, slow, trials=2, seed=1)
    assert 0 < fast.stats.daqp_calls < slow.stats.daqp_calls == slow.stats.qps
    np.testing.assert_allclose(a.p, b.p, rtol=0, atol=1e-6)
