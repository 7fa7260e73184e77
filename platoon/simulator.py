"""The closed-loop simulator: all trials of one controller at once, vectorised over trials and vehicles.

Step k: the error states (eq. 2) are sensed with noise, the controller returns desired velocities, and
eq. 1 moves every vehicle, plus dynamics noise.  The fleet (tau) is drawn once per seed; trial j's noise
comes from its own stream, so every controller of a study sees the same fleet and the same noise.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from platoon.controllers.base import Controller, Observation, Setup
from platoon.model import PlatoonModel, accel_from_v_des, error_state
from platoon.profiles import Reference
from platoon.progress import StepProgress
from platoon.scenarios import Scenario

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Rollout:
    """The trajectories of one controller on one scenario.

    ``p``, ``v``: (trials, K+1, N) [m, m/s]; ``u``: (trials, K, N) the applied accelerations (eq. 3)
    [m/s^2]; ``reference``: the virtual leader; ``tau``: (N,) [s]; ``wall_seconds``: simulation time.
    """

    scenario: Scenario
    controller: str
    seed: int
    tau: np.ndarray
    reference: Reference
    p: np.ndarray
    v: np.ndarray
    u: np.ndarray
    wall_seconds: float

    @property
    def trials(self) -> int:
        return self.p.shape[0]

    @property
    def t(self) -> np.ndarray:
        """Time [s]: (K+1,)."""
        return self.reference.t

    def errors(self) -> np.ndarray:
        """The true error states (eq. 2): (trials, K+1, N, 2) [m, m/s]."""
        return error_state(self.reference.p, self.reference.v, self.p, self.v,
                           self.scenario.headway)


def trial_noise(scenario: Scenario, seed: int, trial: int) -> np.ndarray:
    """Trial ``trial``'s noise: (K, N, 4) = (dyn_pos, dyn_vel, sense_pos, sense_vel) [m, m/s]."""
    rng = np.random.default_rng([seed, 1, trial])
    return rng.standard_normal((scenario.steps, scenario.vehicles, 4)) * scenario.noise.stds


def initial_state(scenario: Scenario, reference: Reference, trials: int) -> tuple[np.ndarray, np.ndarray]:
    """The equilibrium start: ``p_i = p_0 - i d``, ``v_i = v_0``: two (trials, N) arrays [m, m/s]."""
    i = np.arange(1, scenario.vehicles + 1)
    p = np.broadcast_to(reference.p[0] - i * scenario.headway, (trials, scenario.vehicles)).copy()
    v = np.full((trials, scenario.vehicles), reference.v[0])
    return p, v


def simulate(
    scenario: Scenario,
    controller: Controller,
    trials: int = 1,
    seed: int = 0,
    progress: bool = False,
) -> Rollout:
    """Run ``trials`` trials of ``controller`` on ``scenario``; deterministic for a given ``seed``.

    ``progress``: report the steps on stderr (a bar on a terminal, a few lines otherwise; ``StepProgress``).
    """
    if trials < 1:
        raise ValueError(f"trials must be at least 1, got {trials}")
    start = time.perf_counter()
    tau = scenario.taus(seed)
    model = PlatoonModel(tau=tau, dt=scenario.dt, headway=scenario.headway)
    ref = scenario.reference()
    K, N = scenario.steps, scenario.vehicles
    noise = np.stack([trial_noise(scenario, seed, j) for j in range(trials)], axis=0)  # (trials, K, N, 4)
    P = np.empty((trials, K + 1, N))
    V = np.empty((trials, K + 1, N))
    U = np.empty((trials, K, N))
    p, v = initial_state(scenario, ref, trials)
    P[:, 0], V[:, 0] = p, v
    controller.reset(Setup(scenario=scenario, tau=tau, trials=trials))
    with StepProgress(K, f"{controller.name} on {scenario.name}", enabled=progress) as bar:
        for k in range(K):
            sense = noise[:, k, :, 2:]
            x = error_state(ref.p[k], ref.v[k], p, v, scenario.headway) + sense
            obs = Observation(k=k, x=x, v=v, p_est=p - sense[..., 0], v_est=v - sense[..., 1])
            v_des = controller.command(obs)
            U[:, k] = accel_from_v_des(v, v_des, tau)
            p, v = model.step(p, v, v_des)
            p, v = p + noise[:, k, :, 0], v + noise[:, k, :, 1]
            P[:, k + 1], V[:, k + 1] = p, v
            bar.update()
    wall = time.perf_counter() - start
    log.info("%s on %s: %d trials x %d steps in %.2f s", controller.name, scenario.name, trials, K, wall)
    return Rollout(scenario=scenario, controller=controller.name, seed=seed, tau=tau, reference=ref,
                   p=P, v=V, u=U, wall_seconds=wall)
