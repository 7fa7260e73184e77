"""The long-platoon guide's configuration (``trainer.learning.guide``): plain data without torch, so that
``trainer.config`` and ``python -m trainer --help`` need no torch."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

FLAG_PREFIX = "--long-guide-"
"""The CLI spelling of this group's options: ``--long-guide-vehicles`` etc. (TOML table ``[long_guide]``)."""


def _opt(default: Any, flag: str, help: str) -> Any:
    """A field with ``trainer.config.opt``'s metadata (help, flag); the group's flags carry ``FLAG_PREFIX``."""
    return field(default=default, metadata={"help": help, "flag": FLAG_PREFIX + flag})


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
