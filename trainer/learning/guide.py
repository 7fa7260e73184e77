"""The guide loss on a long platoon: the paper's "simulation environment env" of Algorithm 1.

The guide loss of ``trainer.learning.losses`` rolls out the training platoon (N = 1..5) for a few steps from box
points, which cannot see string amplification (the growth of errors down a long platoon) and never
sees a realistic leader.  This module rolls out a *separate* platoon of ``GuideConfig.vehicles`` (30 to
100) vehicles with heterogeneous ``tau_i``, for 15 to 30 s, behind a leader with random acceleration
pulses and braking, with sensing and dynamics noise, all vehicles running the same controller ``pi``
(vectorised torch: one controller pass per time step over every vehicle of every episode).

Per step k (the same order as ``platoon.simulator.simulate``):

* the sensed error state ``x_i = (p_{i-1} - p_i - d, v_{i-1} - v_i) + sensing noise`` (eq. 2);
* ``u_i = pi(x_i)`` [m/s^2] (``pi`` includes its clamp), ``v_des_i = v_i + tau_i u_i`` (eq. 3);
* eq. 1: ``p_i += dt v_i``, ``v_i = (1 - dt/tau_i) v_i + dt/tau_i v_des_i``, plus dynamics noise.

(With the exact change of variable of eq. 3, ``tau_i`` cancels: ``v_i(k+1) = v_i + dt u_i``; the fleet is
still drawn heterogeneous so that the guide platoon is the evaluation platoon.)

The loss terms (``GuideTerms``), each a mean over episodes, steps and vehicles:

* safety: ``w_safe relu(safe_gap - gap)^2``, the true gap ``p_{i-1} - p_i`` [m];
* spacing and velocity tracking: ``w_spacing e_p^2`` [m^2], ``w_velocity e_v^2`` [(m/s)^2] (true errors);
* comfort, as hinges (free below the thresholds): ``w_accel relu(|u| - accel_free)^2`` and
  ``w_jerk relu(|u(k) - u(k-1)| / dt - jerk_free)^2`` (jerk in m/s^3);
* string amplification: ``w_string mean_i relu((log(r_{i+s} + c) - log(r_i + c)) / s)`` where ``r_i`` is
  vehicle i's RMS spacing error over the episode, ``s = string_stride`` and ``c = string_floor`` [m]: the
  growth per vehicle of the error down the platoon costs, whatever its size.  A stride of several
  vehicles averages out the sensing noise, which makes neighbouring ``r_i`` differ at random (measured
  with N_g = 50, 20 s: stride 10 gives 0.018 for k = (1.2, 8) and 0.064 for the string-unstable
  k = (2, 3); stride 1 gives 0.15 and 0.085, noise dominated).

Random leader behaviour only (``leader_velocities``): training is never tuned to one scenario.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import torch

from trainer.learning.guide_config import FLAG_PREFIX, GuideConfig  # noqa: F401 - re-exported (its home: guide_config)

DTYPE = torch.float64
"""The trainer's dtype (``trainer.model.models.DTYPE``)."""

log = logging.getLogger(__name__)

Policy = Callable[[torch.Tensor], torch.Tensor]
"""A controller: error states (M, 2) [m, m/s] -> accelerations (M,) [m/s^2] (its clamp included)."""


@dataclass(frozen=True)
class GuideEpisodes:
    """The random part of a batch of E episodes: ``leader_v`` (E, K+1) [m/s]; ``tau`` (E, N) [s];
    ``noise`` (E, K, N, 4) = (dyn_pos, dyn_vel, sense_pos, sense_vel) [m, m/s];
    ``x0`` (E, N, 2) the initial error states [m, m/s]."""

    leader_v: np.ndarray
    tau: np.ndarray
    noise: np.ndarray
    x0: np.ndarray


@dataclass(frozen=True)
class GuideRollout:
    """Trajectories (torch, float64): ``p``, ``v`` (E, K+1, N) [m, m/s]; ``p_ref``, ``v_ref`` (E, K+1) the
    leader; ``u`` (E, K, N) the applied accelerations [m/s^2]."""

    p: torch.Tensor
    v: torch.Tensor
    p_ref: torch.Tensor
    v_ref: torch.Tensor
    u: torch.Tensor

    def gaps(self) -> torch.Tensor:
        """``p_{i-1} - p_i`` (E, K+1, N) [m] (the leader is vehicle 0)."""
        return torch.cat([self.p_ref[..., None], self.p[..., :-1]], dim=-1) - self.p

    def velocity_errors(self) -> torch.Tensor:
        """``v_{i-1} - v_i`` (E, K+1, N) [m/s]."""
        return torch.cat([self.v_ref[..., None], self.v[..., :-1]], dim=-1) - self.v


@dataclass(frozen=True)
class GuideTerms:
    """The weighted terms of one guide-loss evaluation (scalar tensors); ``total`` is their sum."""

    safety: torch.Tensor
    spacing: torch.Tensor
    velocity: torch.Tensor
    accel: torch.Tensor
    jerk: torch.Tensor
    string: torch.Tensor

    @property
    def total(self) -> torch.Tensor:
        return self.safety + self.spacing + self.velocity + self.accel + self.jerk + self.string

    def as_floats(self) -> dict[str, float]:
        """Each term as a float (for logs)."""
        return {f.name: float(getattr(self, f.name).detach()) for f in fields(self)}


def leader_velocities(
    cfg: GuideConfig, dt: float, rng: np.random.Generator, episodes: int | None = None
) -> np.ndarray:
    """Random leader speeds (E, K+1) [m/s]: ``v0``, then random acceleration pulses and (maybe) one braking.

    The acceleration ``a(k)`` is the sum of the active pulses; ``v(k+1) = clip(v(k) + dt a(k), speed_range)``.
    """
    E = cfg.episodes if episodes is None else episodes
    K = cfg.steps(dt)
    t = dt * np.arange(K)
    v = np.empty((E, K + 1))
    for e in range(E):
        a = np.zeros(K)
        for _ in range(rng.poisson(cfg.pulse_rate * cfg.duration)):
            start = rng.uniform(0.0, cfg.duration)
            length = rng.uniform(*cfg.pulse_duration)
            a[(t >= start) & (t < start + length)] += rng.uniform(-cfg.pulse_accel, cfg.pulse_accel)
        if rng.uniform() < cfg.brake_probability:
            start = rng.uniform(0.0, 0.7 * cfg.duration)
            length = rng.uniform(*cfg.brake_duration)
            a[(t >= start) & (t < start + length)] -= rng.uniform(*cfg.brake_decel)
        v[e, 0] = cfg.v0
        for k in range(K):
            v[e, k + 1] = np.clip(v[e, k] + dt * a[k], *cfg.speed_range)
    return v


def sample_episodes(cfg: GuideConfig, dt: float, rng: np.random.Generator) -> GuideEpisodes:
    """Draw a batch of ``cfg.episodes`` episodes (leader, fleet, noise, initial errors) at step ``dt`` [s]."""
    E, K, N = cfg.episodes, cfg.steps(dt), cfg.vehicles
    lo, hi = cfg.tau_range
    stds = np.array([cfg.dyn_pos, cfg.dyn_vel, cfg.sense_pos, cfg.sense_vel])
    x0 = np.stack([rng.uniform(-cfg.init_spacing, cfg.init_spacing, (E, N)),
                   rng.uniform(-cfg.init_velocity, cfg.init_velocity, (E, N))], axis=-1)
    return GuideEpisodes(
        leader_v=leader_velocities(cfg, dt, rng, E),
        tau=rng.uniform(lo, hi, (E, N)),
        noise=rng.standard_normal((E, K, N, 4)) * stds,
        x0=x0,
    )


def rollout(pi: Policy, episodes: GuideEpisodes, headway: float, dt: float) -> GuideRollout:
    """Simulate the platoon under ``pi`` (the module doc's step); differentiable in ``pi``'s parameters.

    The leader is integrated like the vehicles (``p_0(k+1) = p_0(k) + dt v_0(k)``, ``p_0(0) = 0``); vehicle
    i starts at ``p_i = -i d - x0[i, 0]`` relative to its predecessor, with ``v_i = v_0(0) - sum`` of the
    velocity errors ahead of it, so that its initial error state is ``x0[i]``.
    """
    v_ref = torch.as_tensor(episodes.leader_v, dtype=DTYPE)
    E, K1 = v_ref.shape
    K = K1 - 1
    p_ref = torch.cat([v_ref.new_zeros(E, 1), dt * torch.cumsum(v_ref[:, :-1], dim=1)], dim=1)
    tau = torch.as_tensor(episodes.tau, dtype=DTYPE)
    noise = torch.as_tensor(episodes.noise, dtype=DTYPE)
    x0 = torch.as_tensor(episodes.x0, dtype=DTYPE)
    N = tau.shape[1]
    if noise.shape != (E, K, N, 4) or x0.shape != (E, N, 2):
        raise ValueError(f"episode arrays disagree: leader {tuple(v_ref.shape)}, tau {tuple(tau.shape)}, "
                         f"noise {tuple(noise.shape)}, x0 {tuple(x0.shape)}")
    p = p_ref[:, :1] - torch.cumsum(headway + x0[..., 0], dim=1)
    v = v_ref[:, :1] - torch.cumsum(x0[..., 1], dim=1)
    a = dt / tau
    P, Vs, U = [p], [v], []
    for k in range(K):
        e_p = torch.cat([p_ref[:, k : k + 1], p[:, :-1]], dim=1) - p - headway
        e_v = torch.cat([v_ref[:, k : k + 1], v[:, :-1]], dim=1) - v
        x = torch.stack([e_p, e_v], dim=-1) + noise[:, k, :, 2:]
        u = pi(x.reshape(E * N, 2)).reshape(E, N)
        v_des = v + tau * u
        p, v = p + dt * v + noise[:, k, :, 0], (1.0 - a) * v + a * v_des + noise[:, k, :, 1]
        P.append(p)
        Vs.append(v)
        U.append(u)
    return GuideRollout(p=torch.stack(P, dim=1), v=torch.stack(Vs, dim=1), p_ref=p_ref, v_ref=v_ref,
                        u=torch.stack(U, dim=1))


def guide_terms(traj: GuideRollout, cfg: GuideConfig, dt: float) -> GuideTerms:
    """The weighted loss terms of a rollout at step ``dt`` [s] (see the module doc); ``weight`` not applied."""
    gap = traj.gaps()[:, 1:]  # the states the controls produced
    e_p = gap - cfg.headway
    e_v = traj.velocity_errors()[:, 1:]
    jerk = torch.diff(traj.u, dim=1) / dt
    r = torch.sqrt(e_p.pow(2).mean(dim=1) + 1e-12)  # (E, N) RMS spacing error per vehicle
    s, c = cfg.string_stride, cfg.string_floor
    growth = (torch.log(r[:, s:] + c) - torch.log(r[:, :-s] + c)) / s
    return GuideTerms(
        safety=cfg.w_safe * torch.relu(cfg.safe_gap - gap).pow(2).mean(),
        spacing=cfg.w_spacing * e_p.pow(2).mean(),
        velocity=cfg.w_velocity * e_v.pow(2).mean(),
        accel=cfg.w_accel * torch.relu(traj.u.abs() - cfg.accel_free).pow(2).mean(),
        jerk=cfg.w_jerk * torch.relu(jerk.abs() - cfg.jerk_free).pow(2).mean(),
        string=cfg.w_string * torch.relu(growth).mean(),
    )


def long_platoon_loss(pi: Policy, cfg: GuideConfig, dt: float, rng: np.random.Generator) -> GuideTerms:
    """One evaluation of the guide loss on ``cfg.episodes`` fresh random episodes (``weight`` not applied)."""
    return guide_terms(rollout(pi, sample_episodes(cfg, dt, rng), cfg.headway, dt), cfg, dt)


class LongPlatoonGuide:
    """The guide loss as a ``trainer.learning.learner.ExtraTerm``: ``weight * long_platoon_loss(pi).total`` on fresh
    episodes drawn from the run's RNG at every call; not part of ``train(D)`` (``in_repair`` False)."""

    name = "long_guide"
    in_repair = False

    def __init__(self, cfg: GuideConfig, dt: float, rng: np.random.Generator):
        self.cfg = cfg
        self.dt = dt
        self.rng = rng
        self.last: dict[str, float] = {}

    def __call__(self, networks: Any) -> torch.Tensor:
        """``networks``: a ``trainer.model.models.Networks`` (its controller ``pi`` is rolled out)."""
        terms = long_platoon_loss(networks.pi, self.cfg, self.dt, self.rng)
        self.last = terms.as_floats()
        log.debug("long-platoon guide terms: %s", self.last)
        return self.cfg.weight * terms.total
