"""What every controller sees and returns.

A controller is reset once per run with a ``Setup`` and then asked, every step, for the desired
velocities of all vehicles in all trials at once: arrays are ``(trials, N)``.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from platoon.model import v_des_from_accel
from platoon.scenarios import Scenario


@dataclass(frozen=True)
class Setup:
    """The run a controller is reset for: the scenario, the fleet's ``tau`` (N,) [s] and the trial count."""

    scenario: Scenario
    tau: np.ndarray
    trials: int


@dataclass(frozen=True)
class Observation:
    """What the vehicles know at step k.

    ``x``: (trials, N, 2) the sensed error state (eq. 2, with sensing noise) [m, m/s];
    ``v``: (trials, N) each vehicle's own speed [m/s] (exact: the speed loop of eq. 3 uses it);
    ``p_est``, ``v_est``: (trials, N) the own state as a planner sees it, off by the same sensing noise
    so that its gap to the predecessor's true position equals the sensed one [m, m/s].
    """

    k: int
    x: np.ndarray
    v: np.ndarray
    p_est: np.ndarray
    v_est: np.ndarray


@dataclass(frozen=True)
class ControllerSource:
    """Where a controller comes from, as ``results.json`` records it.

    ``spec``: the command-line spec (``linear``, ``dmpc``, ``neural:PATH``); ``description``: the law in
    one line; for a certificate its ``path`` and the ``sha256`` of the file's bytes.
    """

    spec: str
    description: str
    path: str | None = None
    sha256: str | None = None

    def to_json(self) -> dict[str, str]:
        """The fields that are set, as plain JSON."""
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}


class Controller(Protocol):
    """A platoon controller: ``reset`` once, then ``command`` each step."""

    name: str

    @property
    def source(self) -> ControllerSource:
        """Where the controller comes from (for ``results.json``)."""
        ...

    def reset(self, setup: Setup) -> None:
        """Prepare for a run (precompute, clear any plans)."""
        ...

    def command(self, obs: Observation) -> np.ndarray:
        """The desired velocities v_des: shape (trials, N) [m/s]."""
        ...


class FeedbackController(ABC):
    """A distributed feedback law ``u_i = pi(x_i)`` turned into ``v_des_i = v_i + tau_i u_i`` (eq. 3)."""

    name: str = "feedback"

    def __init__(self) -> None:
        self._tau: np.ndarray | None = None

    def reset(self, setup: Setup) -> None:
        self._tau = np.asarray(setup.tau, dtype=np.float64)

    @abstractmethod
    def accel(self, x: np.ndarray) -> np.ndarray:
        """The acceleration u [m/s^2]: shape (trials, N) from the error states x: (trials, N, 2)."""

    def command(self, obs: Observation) -> np.ndarray:
        if self._tau is None:
            raise RuntimeError(f"{self.name}: reset() must be called before command()")
        return v_des_from_accel(obs.v, self.accel(obs.x), self._tau)
