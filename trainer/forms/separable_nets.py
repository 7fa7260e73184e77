"""The separable form's networks and its loss: ``V(x) = sum_i c_i W(x_i)`` with the supply h, their
linear starts, the per-vehicle boxes and the pair loss (issue 13).

The pair loss at a point (y, z) is ``relu(g(y, z) - h(y) + q h(z) + margin ||(y, z)||_1) / ||(y, z)||_1``
with ``g(y, z) = W(A z + B (pi(y) - pi(z))) - (1 - eps2) W(z)`` (vehicle 1: y = 0 and h(y) = 0).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from trainer.config import TrainConfig
from trainer.impulse_storage import impulse_storage
from trainer.learning.learner import ExtraTerm, tensor
from trainer.learning.losses import guide_loss
from trainer.model.dynamics import PlatoonDynamics
from trainer.model.linear_init import controller_layers, lyapunov_layers
from trainer.model.models import DTYPE, ControllerNet, LeakyMLP
from verifier.claims.string_ceiling import q_star
from verifier.model.known_cases import modal_transform

log = logging.getLogger(__name__)

Box = tuple[np.ndarray, np.ndarray]


class SeparableV(nn.Module):
    """``V(x) = sum_i c_i W(x_i)``: W and the supply h are bias-free scalar networks ``(batch, 2) ->
    (batch,)``; ``c`` (N,) is a buffer (the weights follow from the decay, they are not trained)."""

    def __init__(self, vehicles: int, hidden: int, supply_hidden: int, negative_slope: float, decay: float):
        super().__init__()
        self.W = LeakyMLP(2, hidden, 1, negative_slope, bias=False)
        self.h = LeakyMLP(2, supply_hidden, 1, negative_slope, bias=False)
        self.register_buffer("c", torch.as_tensor(decay ** np.arange(vehicles), dtype=DTYPE))

    def w(self, z: torch.Tensor) -> torch.Tensor:
        return self.W(z)[:, 0]

    def supply(self, z: torch.Tensor) -> torch.Tensor:
        return self.h(z)[:, 0]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(batch, 2N) -> (batch,)."""
        batch = x.shape[0]
        per = self.w(x.reshape(-1, 2)).reshape(batch, -1)
        return per @ self.c


@dataclass
class SeparableNets:
    """What ``ExtraTerm``s see: ``V`` and ``pi`` (as ``models.Networks``)."""

    V: SeparableV
    pi: ControllerNet


def modal_start(cfg: TrainConfig, V: SeparableV, pi: ControllerNet) -> None:
    """W = ||diag(w_modes) T z||_1, h = ||diag(h_modes) T z||_1 (T: the modal coordinates of the linear
    start ``u = k^T z``), pi = k^T z."""
    sep, nets = cfg.separable, cfg.nets
    T = modal_transform(cfg.dt, nets.gains)
    V.W.set_weights(lyapunov_layers(np.diag(sep.w_modes) @ T, nets.lyapunov_hidden or nets.hidden,
                                    nets.negative_slope))
    V.h.set_weights(lyapunov_layers(np.diag(sep.h_modes) @ T, sep.supply_hidden, nets.negative_slope))
    pi.set_weights(controller_layers(nets.gains, nets.hidden, nets.negative_slope))


def impulse_start(cfg: TrainConfig, V: SeparableV, pi: ControllerNet) -> None:
    """W and h built from the linear start's impulse response (``trainer.impulse_storage``, ``--storage
    impulse``: M = ``--impulse-terms``, at the claim's eps2), pi = k^T z.  ValueError when the gains have
    no distinct real closed-loop modes, or a network is too narrow for its rows."""
    sep, nets = cfg.separable, cfg.nets
    store = impulse_storage(nets.gains, cfg.dt, cfg.eps2, sep.impulse_terms)
    V.W.set_weights(lyapunov_layers(store.T_w, nets.lyapunov_hidden or nets.hidden, nets.negative_slope))
    V.h.set_weights(lyapunov_layers(store.T_h, sep.supply_hidden, nets.negative_slope))
    pi.set_weights(controller_layers(nets.gains, nets.hidden, nets.negative_slope))
    log.info("impulse storage: M = %d, construction decay %.5f (q* of the linear start %.5f)", store.terms,
             store.decay, q_star(nets.gains, cfg.dt, cfg.eps2))


def vehicle_boxes(cfg: TrainConfig) -> tuple[Box, Box]:
    """Vehicle 1's box and the followers' (vehicle 2's; all followers must share it)."""
    lo, hi = np.asarray(cfg.box_lower), np.asarray(cfg.box_upper)
    if cfg.vehicles > 2 and not (np.all(lo[2:] == np.tile(lo[2:4], cfg.vehicles - 1))
                                 and np.all(hi[2:] == np.tile(hi[2:4], cfg.vehicles - 1))):
        raise ValueError("the separable form needs vehicles 2..N to share one box")
    b2 = (lo[2:4], hi[2:4]) if cfg.vehicles > 1 else (lo[:2], hi[:2])
    return (lo[:2], hi[:2]), b2


class PairLoss:
    """The separable form's training loss (module doc): the pair hinges over random points of vehicle 1's
    box, of (vehicle 1's, vehicle 2's) boxes and of the followers' pairs, and over D; the supply and
    positivity hinges; the guide loss L_pi on the N-vehicle platoon; the extra terms.  Random points come
    from the run's RNG ``rng``, in a fixed order."""

    def __init__(self, cfg: TrainConfig, nets: SeparableNets, rng: np.random.Generator, lead_decay: float,
                 extra: Sequence[ExtraTerm]):
        self.cfg, self.nets, self.rng, self.lead_decay, self.extra = cfg, nets, rng, lead_decay, list(extra)
        self.dyn = PlatoonDynamics(cfg.vehicles, cfg.dt)
        self.B1, self.B = vehicle_boxes(cfg)

    def pair_values(self, Y: torch.Tensor | None, Z: torch.Tensor, q: float) -> torch.Tensor:
        """``g(y, z) - h(y) + q h(z)`` (batch,); Y None: the leader."""
        dt, eps2, V, pi = self.cfg.dt, self.cfg.eps2, self.nets.V, self.nets.pi
        uz = pi(Z)
        uy = torch.zeros_like(uz) if Y is None else pi(Y)
        nxt = torch.stack([Z[:, 0] + dt * Z[:, 1], Z[:, 1] + dt * (uy - uz)], dim=1)
        value = V.w(nxt) - (1.0 - eps2) * V.w(Z) + q * V.supply(Z)
        return value if Y is None else value - V.supply(Y)

    def _hinge(self, value: torch.Tensor, norm: torch.Tensor) -> torch.Tensor:
        margin = self.cfg.separable.pair_margin
        return (torch.relu(value + margin * norm) / norm.clamp_min(1e-9)).mean()

    def __call__(self, D: list[np.ndarray], batch: int) -> tuple[torch.Tensor, float]:
        """The loss over ``batch`` points per kind and ``batch`` points of D (rows ``(y, z)``, ``y = nan``
        for vehicle 1); (the total, its guide part)."""
        q, ql, rng, V = self.cfg.separable.decay, self.lead_decay, self.rng, self.nets.V
        z1 = tensor(rng.uniform(*self.B1, size=(batch, 2)))
        y2, z2 = tensor(rng.uniform(*self.B1, size=(batch, 2))), tensor(rng.uniform(*self.B, size=(batch, 2)))
        y3, z3 = tensor(rng.uniform(*self.B, size=(batch, 2))), tensor(rng.uniform(*self.B, size=(batch, 2)))
        n1 = z1.abs().sum(1)
        total = self._hinge(self.pair_values(None, z1, ql), n1)
        total = total + self._hinge(self.pair_values(y2, z2, ql), y2.abs().sum(1) + z2.abs().sum(1))
        total = total + self._hinge(self.pair_values(y3, z3, q), y3.abs().sum(1) + z3.abs().sum(1))
        if D:
            P = np.asarray([D[i] for i in rng.integers(0, len(D), size=batch)])
            lead = np.isnan(P[:, 0])
            if lead.any():
                Z = tensor(P[lead, 2:])
                total = total + self._hinge(self.pair_values(None, Z, ql), Z.abs().sum(1))
            if (~lead).any():
                Y, Z = tensor(P[~lead, :2]), tensor(P[~lead, 2:])
                total = total + self._hinge(self.pair_values(Y, Z, q), Y.abs().sum(1) + Z.abs().sum(1))
        zs = torch.cat([z1, z3])
        norm = zs.abs().sum(1)
        total = total + (torch.relu(-V.supply(zs)) / norm).mean()
        total = total + (torch.relu(self.cfg.eps1 * norm - V.w(zs)) / norm).mean()
        lc = self.cfg.losses
        guide_part = 0.0
        if lc.guide_weight > 0:
            lo, hi = np.asarray(self.cfg.box_lower), np.asarray(self.cfg.box_upper)
            X = tensor(rng.uniform(lo, hi, (8, lo.size)))
            guide = lc.guide_weight * guide_loss(self.nets.pi, self.dyn, X, lc)
            guide_part = float(guide.detach())
            total = total + guide
        for term in self.extra:
            total = total + term(self.nets)  # type: ignore[arg-type]
        return total, guide_part
