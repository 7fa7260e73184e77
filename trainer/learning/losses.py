"""The training losses: L_V (paper eq. 8) with margins, the guide loss L_pi (eq. 9), regularisers.

Shapes: ``x`` is (batch, 2N); every loss returns a scalar tensor (a batch mean).  Violations are in
the units of V; the decrease hinge is divided by ``||x||_1`` so that points near the origin weigh as
much as points on the faces (V, and a bias-free pi below its clamp, are positively homogeneous).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from trainer.config import LossConfig
from trainer.model.dynamics import Dynamics
from trainer.model.models import ControllerNet, LyapunovNet


@dataclass
class LossTerms:
    """The parts of one loss evaluation (scalar tensors)."""

    lyapunov: torch.Tensor
    guide: torch.Tensor
    clamp: torch.Tensor

    @property
    def total(self) -> torch.Tensor:
        return self.lyapunov + self.guide + self.clamp


def positivity_violation(V: LyapunovNet, x: torch.Tensor, eps1: float) -> torch.Tensor:
    """``eps1 ||x||_1 - V(x)`` (eq. 7a): (batch,), > 0 violated."""
    return eps1 * x.abs().sum(dim=1) - V(x)


def decrease_violation(
    V: LyapunovNet, pi: ControllerNet, dyn: Dynamics, x: torch.Tensor, eps2: float
) -> torch.Tensor:
    """``V(f(x)) - (1 - eps2) V(x)`` (eq. 7b): (batch,), > 0 violated."""
    return V(dyn.closed_loop(pi, x)) - (1.0 - eps2) * V(x)


def lyapunov_loss(
    V: LyapunovNet,
    pi: ControllerNet,
    dyn: Dynamics,
    x: torch.Tensor,
    eps1: float,
    eps2: float,
    cfg: LossConfig,
) -> torch.Tensor:
    """``lambda1 max(L_pos, 0) + lambda2 max(L_dec, 0)`` at the trained margins, batch mean."""
    norm = x.abs().sum(dim=1).clamp_min(1e-9)
    pos = torch.relu(positivity_violation(V, x, eps1 * cfg.pos_margin)) / norm
    dec = torch.relu(decrease_violation(V, pi, dyn, x, eps2 + cfg.dec_margin)) / norm
    return cfg.lambda1 * pos.mean() + cfg.lambda2 * dec.mean()


def guide_loss(pi: ControllerNet, dyn: Dynamics, x0: torch.Tensor, cfg: LossConfig) -> torch.Tensor:
    """L_pi (eq. 9) over ``cfg.horizon`` steps from ``x0`` (batch, 2N), batch mean.

    * L_safe (the platoon only): ``w_safe relu(safe_distance - (desired_distance + e_p))^2`` per vehicle,
      the actual gap being ``desired_distance + e_p`` [m];
    * L_comf: ``w_accel u^2`` (large accelerations) + ``w_jerk (u(k) - u(k-1))^2`` (large changes of
      speed between steps: the change of the speed step dt u);
    * L_stab: ``w_stab relu(||x(k+1)||_1 - ||x(k)||_1)`` (growth of the error from one step to the next).
    """
    x = x0
    total = x0.new_zeros(())
    u_prev = None
    for _ in range(cfg.horizon):
        u = dyn.controls(pi, x)
        x_next = dyn.step(x, u)
        spacing = dyn.gaps(x_next)  # None for an own linear system: no L_safe
        safe = 0.0 if spacing is None else (
            cfg.w_safe * torch.relu(cfg.safe_distance - (cfg.desired_distance + spacing)).pow(2).sum(dim=1))
        comf = cfg.w_accel * u.pow(2).sum(dim=1)
        if u_prev is not None:
            comf = comf + cfg.w_jerk * (u - u_prev).pow(2).sum(dim=1)
        stab = cfg.w_stab * torch.relu(x_next.abs().sum(dim=1) - x.abs().sum(dim=1))
        total = total + (safe + comf + stab).mean()
        x, u_prev = x_next, u
    return total / cfg.horizon


def clamp_headroom_loss(pi: ControllerNet, x_vehicle: torch.Tensor, cfg: LossConfig) -> torch.Tensor:
    """``relu(|net(x_i)| - (1 - headroom) u_max)``, batch mean over error states (batch, 2).

    Keeps the clamp inactive (the trainer evaluates it on each vehicle's target box), one of the premises
    under which the verifier reduces the decrease condition of a bias-free controller to the box's faces.
    """
    limit = (1.0 - cfg.clamp_headroom) * pi.u_max
    return torch.relu(pi.raw(x_vehicle).abs() - limit).mean()


def start_set_loss(V: LyapunovNet, inner: torch.Tensor, boundary: torch.Tensor) -> torch.Tensor:
    """The start set's objective (issue 22): ``relu(max V(inner) / min V(boundary) - 1)``.

    ``inner``: points of ``s_target * box`` (its corners and uniform points, (k, 2N)); ``boundary``: points of
    the box's faces (m, 2N).  Under the box claim the certified set is ``{V <= rho}``, rho = min of V on the
    boundary, and ``s_target * box`` lies in it when ``max_{s_target box} V <= rho``: the loss pushes the
    inner points inside the level set and the level set's boundary out towards the box's.  Scale-free."""
    rho = V(boundary).min().clamp_min(1e-12)
    return torch.relu(V(inner).max() / rho - 1.0)
