"""Distributed MPC (Zheng et al. 2017; Shaham et al. 2024): plans shared with the follower each step.

Every step, all vehicles solve their QPs (``dmpc_qp``) at once and synchronously: vehicle i uses its
predecessor's plan from the previous step (vehicle 1 uses the reference's own trajectory, which the
virtual leader knows), shifted by one step and extended at constant speed, and its own previous plan.
It applies the first planned desired velocity and broadcasts the rest.
"""

from __future__ import annotations

import time

import numpy as np

from platoon.controllers.base import ControllerSource, Observation, Setup
from platoon.controllers.dmpc_qp import (
    CondensedQP,
    DMPCWeights,
    SolveStats,
    condense,
    predicted_states,
    solve_qps,
    weighted_targets,
)
from platoon.profiles import Reference


def constant_speed_plan(p: np.ndarray, v: np.ndarray, dt: float, horizon: int) -> np.ndarray:
    """States at steps 1..H when driving on at speed v: (..., H, 2) from ``p``, ``v`` (...) [m, m/s]."""
    k = np.arange(1, horizon + 1)
    pos = p[..., None] + dt * k * v[..., None]
    return np.stack([pos, np.broadcast_to(v[..., None], pos.shape)], axis=-1)


def shift_plan(plan: np.ndarray, dt: float) -> np.ndarray:
    """A plan of steps 1..H made at k, as the assumed plan of steps 1..H at k+1: (..., H, 2).

    Drops the first state and appends one more at the last planned speed.
    """
    last = plan[..., -1, :]
    tail = np.stack([last[..., 0] + dt * last[..., 1], last[..., 1]], axis=-1)
    return np.concatenate([plan[..., 1:, :], tail[..., None, :]], axis=-2)


class DMPC:
    """The DMPC baseline; ``stats`` and ``step_seconds`` accumulate over a run (reset clears them).

    ``screen``: accept the batched unconstrained minimiser where it meets the limits (exact, see
    ``dmpc_qp``); ``False`` solves every QP with DAQP.
    """

    def __init__(self, weights: DMPCWeights | None = None, name: str = "dmpc", screen: bool = True):
        self.weights = weights or DMPCWeights()
        self.screen = screen
        self.name = name
        self.stats = SolveStats()
        self.step_seconds: list[float] = []
        self._qp: CondensedQP | None = None
        self._setup: Setup | None = None
        self._ref: Reference | None = None
        self._plans: np.ndarray | None = None  # (trials, N, H, 2), absolute positions

    @property
    def source(self) -> ControllerSource:
        w = self.weights
        return ControllerSource(spec="dmpc", description=f"distributed MPC, horizon H = {w.horizon}, soft terminal "
                                f"cost{'' if self.screen else ', every QP through DAQP'}")

    def reset(self, setup: Setup) -> None:
        self._setup = setup
        self._qp = condense(setup.tau, setup.scenario.dt, self.weights)
        self._ref = setup.scenario.reference(extra_steps=self.weights.horizon + 1)
        self._plans = None
        self.stats = SolveStats()
        self.step_seconds = []

    def reference_window(self, k: int) -> np.ndarray:
        """The reference's states at steps k+1..k+H: (H, 2) [m, m/s]."""
        assert self._ref is not None
        sl = slice(k + 1, k + 1 + self.weights.horizon)
        return np.stack([self._ref.p[sl], self._ref.v[sl]], axis=-1)

    def command(self, obs: Observation) -> np.ndarray:
        if self._setup is None or self._qp is None:
            raise RuntimeError(f"{self.name}: reset() must be called before command()")
        t0 = time.perf_counter()
        scen, H, dt = self._setup.scenario, self.weights.horizon, self._setup.scenario.dt
        if self._plans is None:
            assumed = constant_speed_plan(obs.p_est, obs.v_est, dt, H)
        else:
            assumed = shift_plan(self._plans, dt)
        ref = np.broadcast_to(self.reference_window(obs.k), (assumed.shape[0], 1, H, 2))
        pred = np.concatenate([ref, assumed[:, :-1]], axis=1)
        own_offset = np.stack([obs.p_est, np.zeros_like(obs.p_est)], axis=-1)[..., None, :]
        pred_offset = own_offset + np.array([scen.headway, 0.0])
        c = weighted_targets(self.weights, pred - pred_offset, assumed - own_offset)
        s0 = np.stack([np.zeros_like(obs.v_est), obs.v_est], axis=-1)
        w = solve_qps(self._qp, s0, c, scen.accel_limits, scen.speed_limits, self.stats, self.screen)
        self._plans = predicted_states(self._qp, s0, w) + own_offset
        self.step_seconds.append(time.perf_counter() - t0)
        return w[..., 0]
