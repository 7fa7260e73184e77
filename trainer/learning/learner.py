"""The optimisation side of Algorithm 1: batches, the loss assembly, the inner loop and ``train(D)``.

``Learner`` owns the networks, the dynamics and the optimiser; it draws its random points from the run's
numpy RNG (``TrainState.rng``), in a fixed order, so a run is reproducible from its seed.

**The loss assembly** (``Learner.terms``) is ``L_V + guide_weight L_pi + clamp_weight L_clamp`` plus any
``ExtraTerm`` (named scalar terms, e.g. a guide loss on a long platoon): the inner loop minimises all of
them; ``train(D)`` repairs the conditions and minimises ``L_V + L_clamp`` and the extra terms whose
``in_repair`` is true.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import torch

from trainer.config import TrainConfig
from trainer.learning.dataset import ViolationSet
from trainer.learning.guide import LongPlatoonGuide
from trainer.learning.losses import (
    clamp_headroom_loss,
    decrease_violation,
    guide_loss,
    lyapunov_loss,
    positivity_violation,
    start_set_loss,
)
from trainer.learning.sampling import on_faces, uniform, vertices_sample
from trainer.model.dynamics import dynamics
from trainer.model.models import DTYPE, Networks

log = logging.getLogger(__name__)


class ExtraTerm(Protocol):
    """One more weighted loss term: ``term(networks)`` is a scalar tensor (already weighted)."""

    name: str
    in_repair: bool

    def __call__(self, networks: Networks) -> torch.Tensor: ...


@dataclass
class LossTerms:
    """The parts of one loss evaluation (scalar tensors, weights applied)."""

    lyapunov: torch.Tensor
    guide: torch.Tensor
    clamp: torch.Tensor
    extra: dict[str, torch.Tensor] = field(default_factory=dict)
    repair_extra: tuple[str, ...] = ()

    @property
    def total(self) -> torch.Tensor:
        """What the inner loop minimises: every term."""
        out = self.lyapunov + self.guide + self.clamp
        for value in self.extra.values():
            out = out + value
        return out

    @property
    def repair(self) -> torch.Tensor:
        """What ``train(D)`` minimises: L_V, L_clamp and the extra terms marked ``in_repair``."""
        out = self.lyapunov + self.clamp
        for name in self.repair_extra:
            out = out + self.extra[name]
        return out


def tensor(X: np.ndarray) -> torch.Tensor:
    """Points (k, n) or one point (n,) as a float64 tensor (k, n)."""
    return torch.as_tensor(np.atleast_2d(X), dtype=DTYPE)


@dataclass(frozen=True)
class InnerLoopStats:
    """``steps`` optimiser steps taken; mean L_V and mean (weighted) L_pi over them."""

    steps: int
    loss_v: float
    loss_pi: float


class Learner:
    """The networks' optimisation (see the module doc).  ``extra_terms``: added to the loss assembly."""

    def __init__(
        self,
        cfg: TrainConfig,
        networks: Networks,
        rng: np.random.Generator,
        extra_terms: Sequence[ExtraTerm] = (),
    ):
        self.cfg = cfg
        self.networks = networks
        self.rng = rng
        self.extra_terms = list(extra_terms)
        self.dyn = dynamics(cfg)
        self.opt = torch.optim.Adam(networks.parameters(), lr=cfg.lr, weight_decay=cfg.losses.weight_decay)

    # -- points -------------------------------------------------------------------------------------
    def box_points(self, lo: np.ndarray, hi: np.ndarray, count: int) -> np.ndarray:
        """``count`` random points of the box, half interior, half on its faces: (count, 2N)."""
        half = count // 2
        return np.concatenate([uniform(self.rng, lo, hi, half), on_faces(self.rng, lo, hi, count - half)])

    def vehicle_boundary(self, count: int) -> np.ndarray:
        """Each vehicle's own error box of the *target* box: its 4 vertices and ``count`` boundary points,
        stacked (N * (4 + count), 2) (an own linear system: 64 vertices of the whole box and ``4 count`` points
        of its faces, (64 + 4 count, n)).  The clamp headroom is enforced there from the first episode on, so
        every curriculum stage (and every rollback target) keeps the clamp inactive on the final box."""
        lo, hi = self.cfg.box(1.0)
        if self.cfg.plant is not None:  # an own linear system: pi sees the whole state, on the whole box
            return np.concatenate([vertices_sample(self.rng, lo, hi, 64), on_faces(self.rng, lo, hi, count * 4)])
        pts = []
        for i in range(self.cfg.vehicles):
            vlo, vhi = lo[2 * i : 2 * i + 2], hi[2 * i : 2 * i + 2]
            corners = np.array([[vlo[0], vlo[1]], [vlo[0], vhi[1]], [vhi[0], vlo[1]], [vhi[0], vhi[1]]])
            pts += [corners, on_faces(self.rng, vlo, vhi, count)]
        return np.concatenate(pts)

    # -- losses -------------------------------------------------------------------------------------
    def terms(self, X_state: np.ndarray, X_guide: np.ndarray, repair: bool = False) -> LossTerms:
        """The loss assembly: L_V on ``X_state`` (k, 2N), L_pi from ``X_guide`` (g, 2N), L_clamp on each
        vehicle's target box, then the extra terms (with ``repair``: only those ``in_repair``, the others
        are not evaluated)."""
        cfg, lc, nets = self.cfg, self.cfg.losses, self.networks
        x = tensor(X_state)
        lv = lyapunov_loss(nets.V, nets.pi, self.dyn, x, cfg.eps1, cfg.eps2, lc)
        lpi = lc.guide_weight * guide_loss(nets.pi, self.dyn, tensor(X_guide), lc)
        if lc.clamp_weight > 0:
            lclamp = lc.clamp_weight * clamp_headroom_loss(nets.pi, tensor(self.vehicle_boundary(16)), lc)
        else:
            lclamp = x.new_zeros(())
        extra = {term.name: term(nets) for term in self.extra_terms if term.in_repair or not repair}
        repair = tuple(term.name for term in self.extra_terms if term.in_repair)
        return LossTerms(lv, lpi, lclamp, extra, repair)

    def violates(self, x: np.ndarray) -> bool:
        """True when the state (2N,) violates a condition at the trained margins."""
        cfg, lc, nets = self.cfg, self.cfg.losses, self.networks
        with torch.no_grad():
            t = tensor(x)
            pos = positivity_violation(nets.V, t, cfg.eps1 * lc.pos_margin)
            dec = decrease_violation(nets.V, nets.pi, self.dyn, t, cfg.eps2 + lc.dec_margin)
        return bool(pos.item() > 0 or dec.item() > 0)

    def _step(self, loss: torch.Tensor) -> None:
        self.opt.zero_grad()
        loss.backward()
        self.opt.step()

    # -- the two training phases --------------------------------------------------------------------
    def inner_loop(self, x0: np.ndarray, lo: np.ndarray, hi: np.ndarray, D: ViolationSet) -> InnerLoopStats:
        """Simulate the closed loop from ``x0`` (2N,), one optimiser step per simulation step on every
        term; violating states go to D.  Stops after ``inner_steps`` or once ``||x||_1`` is small."""
        cfg = self.cfg
        x = x0.copy()
        lv_sum = lpi_sum = 0.0
        steps = 0
        stop = cfg.stop_norm * float(np.abs(hi).max())
        for _ in range(cfg.inner_steps):
            if np.abs(x).sum() < stop:
                break
            if self.violates(x):
                D.add(x)
            k = cfg.batch // 2
            X = np.concatenate([x[None, :], D.sample(self.rng, k), self.box_points(lo, hi, k)])
            G = np.concatenate([x[None, :], uniform(self.rng, lo, hi, 15)])
            terms = self.terms(X, G)
            self._step(terms.total)
            lv_sum += terms.lyapunov.item()
            lpi_sum += terms.guide.item()
            steps += 1
            with torch.no_grad():
                x = self.dyn.closed_loop(self.networks.pi, tensor(x)).numpy()[0]
        return InnerLoopStats(steps, lv_sum / max(steps, 1), lpi_sum / max(steps, 1))

    def train_on_D(self, lo: np.ndarray, hi: np.ndarray, D: ViolationSet) -> None:
        """``train(D)``: epochs over D plus as many random box points, minibatches of ``batch``, on
        ``LossTerms.repair`` (the guide loss acts in the inner loop)."""
        cfg = self.cfg
        for _ in range(cfg.train_epochs):
            pool = np.concatenate([D.points, self.box_points(lo, hi, max(len(D), cfg.batch))])
            order = self.rng.permutation(pool.shape[0])
            for start in range(0, pool.shape[0], cfg.batch):
                X = pool[order[start : start + cfg.batch]]
                self._step(self.terms(X, uniform(self.rng, lo, hi, 16), repair=True).repair)

    def rollback(self, anchor: dict[str, dict[str, torch.Tensor]]) -> None:
        """Back to the networks of ``anchor`` (``TrainState.snapshot``): fresh optimiser moments and the
        learning rate times ``rollback_lr_factor`` (at least lr/64), a shrinking trust region."""
        self.networks.V.load_state_dict(anchor["V"])
        self.networks.pi.load_state_dict(anchor["pi"])
        self.opt.state.clear()
        for group in self.opt.param_groups:
            group["lr"] = max(group["lr"] * self.cfg.rollback_lr_factor, self.cfg.lr / 64.0)


class StartSetTerm:
    """``start_set_weight * start_set_loss`` (``trainer.learning.losses``) on the target box: the corners and 256
    uniform points of ``start_set_target * box`` against 512 points of the box's faces, fresh at every
    call; part of ``train(D)`` too (``in_repair``), since a repair must not shrink the start set."""

    name = "start_set"
    in_repair = True

    def __init__(self, cfg: TrainConfig, rng: np.random.Generator):
        self.lo, self.hi = np.asarray(cfg.box_lower), np.asarray(cfg.box_upper)
        self.target, self.weight, self.rng = cfg.losses.start_set_target, cfg.losses.start_set_weight, rng
        n = self.lo.shape[0]
        bits = np.array(np.meshgrid(*[[0.0, 1.0]] * n)).reshape(n, -1).T if n <= 12 else self.rng.integers(
            0, 2, size=(4096, n)).astype(float)
        self.corners = self.lo + bits * (self.hi - self.lo)

    def __call__(self, networks: Networks) -> torch.Tensor:
        inner = self.target * np.vstack([self.corners, self.rng.uniform(self.lo, self.hi, size=(256, len(self.lo)))])
        boundary = on_faces(self.rng, self.lo, self.hi, 512)
        return self.weight * start_set_loss(networks.V, tensor(inner), tensor(boundary))


def extra_terms(cfg: TrainConfig, rng: np.random.Generator) -> list[ExtraTerm]:
    """The extra loss terms that ``cfg`` asks for, drawing from the run's RNG ``rng``: the long-platoon
    guide loss (``trainer.learning.guide``) when ``cfg.long_guide.weight > 0``, the start-set loss when
    ``cfg.losses.start_set_target > 0``, the robust-invariance loss (``trainer.learning.robust_claim``) when
    ``cfg.leader_accel_max > 0``."""
    terms: list[ExtraTerm] = []
    if cfg.long_guide.weight > 0:
        terms.append(LongPlatoonGuide(cfg.long_guide, cfg.dt, rng))
    if cfg.losses.start_set_target > 0:
        terms.append(StartSetTerm(cfg, rng))
    if cfg.leader_accel_max > 0:
        from trainer.learning.robust_claim import RobustTerm

        terms.append(RobustTerm(cfg, rng))
    return terms
