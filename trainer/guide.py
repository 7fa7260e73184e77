"""The guide loss on a long platoon: the paper's "simulation environment env" of Algorithm 1.

The guide loss of ``trainer.losses`` rolls out the training platoon (N = 1..5) for a few steps from box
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
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import torch

DTYPE = torch.float64
"""The trainer's dtype (``trainer.models.DTYPE``; not imported from there: ``trainer.config`` imports this module)."""

log = logging.getLogger(__name__)

FLAG_PREFIX = "--long-guide-"
"""The CLI spelling of this group's options: ``--long-guide-vehicles`` etc. (TOML table ``[long_guide]``)."""


def _opt(default: Any, flag: str, help: str) -> Any:
    """A field with ``trainer.config.opt``'s metadata (help, flag); the group's flags carry ``FLAG_PREFIX``."""
    return field(default=default, metadata={"help": help, "flag": FLAG_PREFIX + flag})


Policy = Callable[[torch.Tensor], torch.Tensor]
"""A controller: error states (M, 2) [m, m/s] -> accelerations (M,) [m/s^2] (its clamp included)."""


@dataclass(frozen=True)
class GuideConfig:
    """The guide platoon, its random leader, its noise and the loss weights (defaults: the paper's 5 m setting).

    ``weight``: the term's weight in the inner loop (0: off).
    Platoon: ``vehicles`` N_g; ``episodes`` rolled out in parallel per loss evaluation; ``duration`` [s]
    (the step is the training run's dt); ``headway`` d [m]; ``tau_range`` tau_i ~ U[lo, hi] [s], drawn per episode;
    ``v0`` the initial speed [m/s]; ``init_spacing``/``init_velocity``: initial errors ~ U[-h, h]
    [m, m/s] per vehicle.
    Leader: acceleration pulses arrive at ``pulse_rate`` per second (Poisson), each of amplitude
    U[-pulse_accel, pulse_accel] [m/s^2] for U[``pulse_duration``] s; with probability ``brake_probability``
    per episode one braking of U[``brake_decel``] m/s^2 for U[``brake_duration``] s; the leader's speed is
    kept in ``speed_range`` [m/s].
    Noise (standard deviations per step, as ``platoon.scenarios.Noise``): ``dyn_pos`` [m], ``dyn_vel``
    [m/s] on the state after eq. 1, ``sense_pos`` [m], ``sense_vel`` [m/s] on the sensed error state.
    Loss (see the module doc): ``safe_gap`` [m], ``accel_free`` [m/s^2], ``jerk_free`` [m/s^3],
    ``string_floor`` [m], ``string_stride`` (vehicles) and the weights ``w_*``.
    """

    weight: float = _opt(0.0, "weight", "weight of the long-platoon guide loss in the inner loop (0: off)")
    vehicles: int = _opt(50, "vehicles", "N_g, the guide platoon's vehicles")
    episodes: int = _opt(4, "episodes", "episodes rolled out in parallel per loss evaluation")
    duration: float = _opt(20.0, "duration", "each episode's length [s]")
    headway: float = _opt(5.0, "headway", "the guide platoon's headway d [m]")
    tau_range: tuple[float, float] = _opt((0.2, 0.8), "tau-range", "tau_i ~ U[lo, hi] [s], drawn per episode")
    v0: float = _opt(20.0, "v0", "the initial speed [m/s]")
    init_spacing: float = _opt(0.0, "init-spacing", "initial spacing errors ~ U[-this, this] [m]")
    init_velocity: float = _opt(0.0, "init-velocity", "initial velocity errors ~ U[-this, this] [m/s]")
    pulse_rate: float = _opt(0.15, "pulse-rate", "the leader's acceleration pulses per second (Poisson)")
    pulse_accel: float = _opt(1.5, "pulse-accel", "a pulse's amplitude ~ U[-this, this] [m/s^2]")
    pulse_duration: tuple[float, float] = _opt((1.0, 4.0), "pulse-duration", "a pulse's length ~ U[lo, hi] [s]")
    brake_probability: float = _opt(0.5, "brake-probability", "probability of one braking per episode")
    brake_decel: tuple[float, float] = _opt((2.0, 4.0), "brake-decel", "the braking's deceleration ~ U[lo, hi] [m/s^2]")
    brake_duration: tuple[float, float] = _opt((1.0, 3.0), "brake-duration", "the braking's length ~ U[lo, hi] [s]")
    speed_range: tuple[float, float] = _opt((0.0, 40.0), "speed-range", "the leader's speed is kept in [lo, hi] [m/s]")
    dyn_pos: float = _opt(0.01, "dyn-pos", "dynamics noise on positions, std per step [m]")
    dyn_vel: float = _opt(0.01, "dyn-vel", "dynamics noise on velocities, std per step [m/s]")
    sense_pos: float = _opt(0.05, "sense-pos", "sensing noise on the spacing error, std [m]")
    sense_vel: float = _opt(0.05, "sense-vel", "sensing noise on the velocity error, std [m/s]")
    safe_gap: float = _opt(2.0, "safe-gap", "the safety hinge acts below this gap [m]")
    accel_free: float = _opt(1.2, "accel-free", "the comfort hinge on |u| is free below this [m/s^2]")
    jerk_free: float = _opt(1.0, "jerk-free", "the comfort hinge on the jerk is free below this [m/s^3]")
    string_floor: float = _opt(0.01, "string-floor", "c in the string term's log(r + c) [m]")
    string_stride: int = _opt(10, "string-stride", "the string term compares vehicles i and i + this")
    w_safe: float = _opt(10.0, "w-safe", "weight of the safety hinge")
    w_spacing: float = _opt(3.0, "w-spacing", "weight of the spacing error squared")
    w_velocity: float = _opt(0.1, "w-velocity", "weight of the velocity error squared")
    w_accel: float = _opt(0.1, "w-accel", "weight of the |u| hinge squared")
    w_jerk: float = _opt(0.0008, "w-jerk", "weight of the jerk hinge squared")
    w_string: float = _opt(1.0, "w-string", "weight of the string-amplification term")

    def __post_init__(self) -> None:
        def check(ok: bool, what: str) -> None:
            if not ok:
                raise ValueError(f"guide: {what}")

        check(self.vehicles >= 2, f"vehicles must be at least 2, got {self.vehicles}")
        check(self.episodes >= 1, f"episodes must be at least 1, got {self.episodes}")
        check(self.duration > 0, f"duration must be positive, got {self.duration}")
        check(self.headway > 0, f"headway must be positive, got {self.headway}")
        check(0 < self.tau_range[0] <= self.tau_range[1], f"tau_range must satisfy 0 < lo <= hi, got {self.tau_range}")
        for name in ("pulse_duration", "brake_decel", "brake_duration", "speed_range"):
            lo, hi = getattr(self, name)
            check(0 <= lo <= hi, f"{name} must satisfy 0 <= lo <= hi, got {(lo, hi)}")
        check(0 <= self.brake_probability <= 1, "brake_probability must be in [0, 1]")
        check(self.string_floor > 0, "string_floor must be positive")
        check(1 <= self.string_stride < self.vehicles,
              f"string_stride must be in [1, vehicles), got {self.string_stride}")
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and (not np.isfinite(value) or (f.name != "v0" and value < 0)):
                raise ValueError(f"guide: {f.name} must be finite and non-negative, got {value}")

    def steps(self, dt: float) -> int:
        """K = round(duration / dt), at least 2 (the jerk needs two controls)."""
        return max(2, int(round(self.duration / dt)))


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
    """The guide loss as a ``trainer.learner.ExtraTerm``: ``weight * long_platoon_loss(pi).total`` on fresh
    episodes drawn from the run's RNG at every call; not part of ``train(D)`` (``in_repair`` False)."""

    name = "long_guide"
    in_repair = False

    def __init__(self, cfg: GuideConfig, dt: float, rng: np.random.Generator):
        self.cfg = cfg
        self.dt = dt
        self.rng = rng
        self.last: dict[str, float] = {}

    def __call__(self, networks: Any) -> torch.Tensor:
        """``networks``: a ``trainer.models.Networks`` (its controller ``pi`` is rolled out)."""
        terms = long_platoon_loss(networks.pi, self.cfg, self.dt, self.rng)
        self.last = terms.as_floats()
        log.debug("long-platoon guide terms: %s", self.last)
        return self.cfg.weight * terms.total
