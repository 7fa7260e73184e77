"""The closed loops in torch: the platoon's error dynamics (paper eq. 5, the same matrices as
``verifier.compiled.linear``) and an own linear system's (``trainer.model.linear_plant``); ``dynamics(cfg)`` picks one.

Platoon: x = (x_1, ..., x_N), x_i = (spacing error [m], velocity error [m/s]) with respect to the predecessor;
x_i(k+1) = A x_i + B (u_{i-1} - u_i), u_0 = 0 (the leader's reference), dt in s.  Own system: x+ = A x + B pi(x).
"""

from __future__ import annotations

import torch

from trainer.config import TrainConfig
from trainer.model.linear_plant import LinearPlant
from trainer.model.models import DTYPE, ControllerNet
from verifier.compiled.linear import platoon_matrices


class PlatoonDynamics:
    """``step(x, u)``: (batch, 2N), (batch, N) -> (batch, 2N); ``controls(pi, x)``: (batch, N)."""

    def __init__(self, vehicles: int, dt: float):
        A, B = platoon_matrices(vehicles, dt)
        self.vehicles = vehicles
        self.dt = dt
        self.A = torch.as_tensor(A, dtype=DTYPE)
        self.B = torch.as_tensor(B, dtype=DTYPE)

    def controls(self, pi: ControllerNet, x: torch.Tensor) -> torch.Tensor:
        """Every vehicle's ``u_i = pi(x_i)``: one batched pass over the (batch * N, 2) error states."""
        batch = x.shape[0]
        return pi(x.reshape(batch * self.vehicles, 2)).reshape(batch, self.vehicles)

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``A x + B u``."""
        return x @ self.A.T + u @ self.B.T

    def closed_loop(self, pi: ControllerNet, x: torch.Tensor) -> torch.Tensor:
        """``f(x) = A x + B pi(x)``."""
        return self.step(x, self.controls(pi, x))

    def gaps(self, x: torch.Tensor) -> torch.Tensor:
        """Each vehicle's spacing error (batch, N) [m] (the guide loss's L_safe adds the desired distance)."""
        return x[:, 0::2]


class LinearDynamics:
    """``step(x, u)``: (batch, n), (batch, m) -> (batch, n); ``controls(pi, x)``: (batch, m) (pi sees x)."""

    def __init__(self, plant: LinearPlant):
        A, B = plant.arrays()
        self.m = plant.m
        self.A = torch.as_tensor(A, dtype=DTYPE)
        self.B = torch.as_tensor(B, dtype=DTYPE)

    def controls(self, pi: ControllerNet, x: torch.Tensor) -> torch.Tensor:
        """``u = pi(x)``: (batch, m)."""
        return pi(x).reshape(x.shape[0], self.m)

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``A x + B u``."""
        return x @ self.A.T + u @ self.B.T

    def closed_loop(self, pi: ControllerNet, x: torch.Tensor) -> torch.Tensor:
        """``f(x) = A x + B pi(x)``."""
        return self.step(x, self.controls(pi, x))

    def gaps(self, x: torch.Tensor) -> None:
        """No vehicles, no gaps: L_safe is the platoon's only."""
        return None


Dynamics = PlatoonDynamics | LinearDynamics


def dynamics(cfg: TrainConfig) -> Dynamics:
    """The run's closed loop: its own linear system when ``cfg.plant`` is set, else the platoon."""
    return PlatoonDynamics(cfg.vehicles, cfg.dt) if cfg.plant is None else LinearDynamics(cfg.plant)
