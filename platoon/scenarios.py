"""Named scenarios: the paper's 100-vehicle simulation, its hardware setting, braking and a sinusoid.

A scenario fixes the platoon (N, headway d, the range tau_i is drawn from), the reference profile, the
noise levels and the input limits used by the DMPC.  ``SCENARIOS`` maps names to scenarios;
``get_scenario`` looks one up with a clear error.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from platoon.profiles import Profile, RampProfile, Reference, SinusoidProfile, reference_from_velocities


@dataclass(frozen=True)
class Noise:
    """Standard deviations of the Gaussian noise, per time step.

    ``dyn_pos`` [m], ``dyn_vel`` [m/s]: added to each vehicle's position and velocity after eq. 1;
    ``sense_pos`` [m], ``sense_vel`` [m/s]: added to the sensed error state x_i (eq. 2).
    """

    dyn_pos: float = 0.0
    dyn_vel: float = 0.0
    sense_pos: float = 0.0
    sense_vel: float = 0.0

    def scaled(self, factor: float) -> Noise:
        """Every standard deviation times ``factor``."""
        return Noise(*(factor * s for s in dataclasses.astuple(self)))

    @property
    def stds(self) -> np.ndarray:
        """``(dyn_pos, dyn_vel, sense_pos, sense_vel)``: shape (4,)."""
        return np.array(dataclasses.astuple(self), dtype=np.float64)


@dataclass(frozen=True)
class Scenario:
    """A platoon experiment.

    ``vehicles``: N; ``headway``: d [m]; ``dt`` [s]; ``duration`` [s]; ``tau_range``: tau_i ~
    U[lo, hi] [s] (lo == hi: homogeneous); ``profile``: the reference speed; ``noise``: see ``Noise``;
    ``accel_limits`` [m/s^2] and ``speed_limits`` [m/s]: the DMPC's constraints on u and v_des;
    ``trials``: the default number of trials.
    """

    name: str
    description: str
    vehicles: int
    headway: float
    dt: float
    duration: float
    tau_range: tuple[float, float]
    profile: Profile
    noise: Noise
    accel_limits: tuple[float, float] = (-3.0, 3.0)
    speed_limits: tuple[float, float] = (0.0, 40.0)
    trials: int = 10

    def __post_init__(self) -> None:
        if self.vehicles < 1:
            raise ValueError(f"vehicles must be at least 1, got {self.vehicles}")
        if self.duration < self.dt:
            raise ValueError(f"duration {self.duration} s is shorter than one step dt = {self.dt} s")
        lo, hi = self.tau_range
        if not 0.0 < lo <= hi:
            raise ValueError(f"tau_range must satisfy 0 < lo <= hi, got {self.tau_range}")

    @property
    def steps(self) -> int:
        """K = round(duration / dt), the number of simulated steps."""
        return int(round(self.duration / self.dt))

    def taus(self, seed: int) -> np.ndarray:
        """The vehicles' tau_i [s], shape (N,), drawn once per seed (the same fleet in every trial)."""
        lo, hi = self.tau_range
        rng = np.random.default_rng([seed, 0])
        return rng.uniform(lo, hi, size=self.vehicles) if hi > lo else np.full(self.vehicles, lo)

    def reference(self, extra_steps: int = 0) -> Reference:
        """The reference trajectory over ``steps + extra_steps`` steps (extra: a DMPC's look-ahead)."""
        return reference_from_velocities(self.profile.velocities(self.dt, self.steps + extra_steps), self.dt)

    def with_overrides(
        self, vehicles: int | None = None, duration: float | None = None, noise_scale: float | None = None
    ) -> Scenario:
        """A copy with N, the duration or the noise scale changed (``None`` keeps the value)."""
        changes: dict[str, object] = {}
        if vehicles is not None:
            changes["vehicles"] = vehicles
        if duration is not None:
            changes["duration"] = duration
        if noise_scale is not None:
            changes["noise"] = self.noise.scaled(noise_scale)
        return dataclasses.replace(self, **changes)


def _hardware_profile() -> RampProfile:
    """About 4 m/s on the straights, 1.5 m/s in the curves of a 4 m x 8 m oval, a sudden stop at 30 s."""
    laps = []
    for lap in range(5):
        t0 = 5.0 * lap
        laps += [(t0, 4.0, 2.0), (t0 + 3.0, 1.5, 3.0)]
    return RampProfile(v0=0.0, waypoints=(*laps[:-1], (30.0, 0.0, 3.0)))


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario(
            name="paper-100",
            description="paper's simulation: N=100, d=5 m, tau~U[0.2,0.8] s, 20->25->20 m/s at 1 m/s^2",
            vehicles=100, headway=5.0, dt=0.1, duration=60.0, tau_range=(0.2, 0.8),
            profile=RampProfile(v0=20.0, waypoints=((5.0, 25.0, 1.0), (25.0, 20.0, 1.0))),
            noise=Noise(dyn_pos=0.01, dyn_vel=0.01, sense_pos=0.05, sense_vel=0.05),
        ),
        Scenario(
            name="hardware-5",
            description="paper's hardware setting: N=5, d=0.75 m, tau=0.3 s, aggressive leader up to "
            "4 m/s, sudden stop at 30 s",
            vehicles=5, headway=0.75, dt=0.1, duration=35.0, tau_range=(0.3, 0.3),
            profile=_hardware_profile(),
            noise=Noise(dyn_pos=0.002, dyn_vel=0.005, sense_pos=0.01, sense_vel=0.02),
            speed_limits=(0.0, 6.0),
        ),
        Scenario(
            name="braking",
            description="N=20, d=5 m, tau~U[0.2,0.8] s, 20 m/s then emergency braking to rest at 4 m/s^2",
            vehicles=20, headway=5.0, dt=0.1, duration=30.0, tau_range=(0.2, 0.8),
            profile=RampProfile(v0=20.0, waypoints=((5.0, 0.0, 4.0),)),
            noise=Noise(dyn_pos=0.01, dyn_vel=0.01, sense_pos=0.05, sense_vel=0.05),
            accel_limits=(-6.0, 3.0),
        ),
        Scenario(
            name="sinusoid",
            description="N=20, d=5 m, tau~U[0.2,0.8] s, 20 +- 2 m/s with a 10 s period",
            vehicles=20, headway=5.0, dt=0.1, duration=60.0, tau_range=(0.2, 0.8),
            profile=SinusoidProfile(v0=20.0, amplitude=2.0, period=10.0, start=5.0),
            noise=Noise(dyn_pos=0.01, dyn_vel=0.01, sense_pos=0.05, sense_vel=0.05),
        ),
    )
}


class UnknownScenarioError(KeyError):
    """A scenario name not in ``SCENARIOS``; ``str()`` is a one-line message naming the choices."""

    def __str__(self) -> str:
        return str(self.args[0])


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name``; raises ``UnknownScenarioError`` listing the known names."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise UnknownScenarioError(
            f"unknown scenario {name!r}; choose from: {', '.join(SCENARIOS)}"
        ) from None
