"""``python -m trainer --lyapunov-form separable``: train W, h and pi on the pair conditions of a separable
certificate (issue 13), with the pair MILPs as the oracle.

Training does not depend on N: the pair conditions involve one vehicle and its predecessor, so the
oracle is asked about a 3-vehicle probe (its parts are the three pair MILPs of the paper's box: vehicle
1, vehicle 2, the followers) and the final certificate is written for ``--vehicles`` N.

Per episode:

1. ``inner_steps`` optimiser steps on the pair loss (below) over random points of the boxes, the
   counterexample set D, the supply and positivity hinges, and the guide loss L_pi on the N-vehicle
   platoon (plus the extra terms of ``learner.extra_terms``, e.g. a long-platoon guide);
2. the probe certificate with weights ``c_{i+1} = q_i c_i`` (``q = --decay`` for the followers,
   ``--lead-decay`` for vehicles 1 and 2) goes to the oracle
   (in-process or ``--verifier-url``; ``verifier.compositional``);
3. verified: certify the largest decays by bisection (``trainer.separable.certified_decay``) and write
   ``DIR/checkpoint.json`` for N vehicles; otherwise the worst points (y, z) of the failed parts, and a
   neighbourhood of each, go to D.

The pair loss at a point (y, z) is ``relu(g(y, z) - h(y) + q h(z) + margin ||(y, z)||_1) / ||(y, z)||_1``
with ``g(y, z) = W(A z + B (pi(y) - pi(z))) - (1 - eps2) W(z)`` (vehicle 1: y = 0 and h(y) = 0).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from trainer.checkpoint import prepare_run_dir, write_checkpoint
from trainer.config import TrainConfig
from trainer.dynamics import PlatoonDynamics
from trainer.learner import extra_terms, tensor
from trainer.linear_init import controller_layers, lyapunov_layers
from trainer.losses import guide_loss
from trainer.models import DTYPE, ControllerNet, LeakyMLP, build_controller
from trainer.oracle import Oracle
from trainer.separable import certified_decay, positivity_eps1, separable_doc, weights_from_decays
from verifier.certificate import Certificate, certificate_to_json
from verifier.compositional import plan_parts
from verifier.known_cases import modal_transform
from verifier.options import VerifyOptions
from verifier.results import Status

log = logging.getLogger(__name__)

PROBE_VEHICLES = 4
"""The oracle's platoon: vehicle 1, vehicle 2 (its predecessor has vehicle 1's box), vehicle 3 (the
followers' pair, at the trained decay) and vehicle 4 (the last, q = 0): every distinct pair MILP."""
FOLLOWER = 3
"""The probe vehicle whose pair MILP stands for vehicles 3..N of the N-vehicle certificate."""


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
class _Nets:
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


def vehicle_boxes(cfg: TrainConfig) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """Vehicle 1's box and the followers' (vehicle 2's; all followers must share it)."""
    lo, hi = np.asarray(cfg.box_lower), np.asarray(cfg.box_upper)
    if cfg.vehicles > 2 and not (np.all(lo[2:] == np.tile(lo[2:4], cfg.vehicles - 1))
                                 and np.all(hi[2:] == np.tile(hi[2:4], cfg.vehicles - 1))):
        raise ValueError("the separable form needs vehicles 2..N to share one box")
    b2 = (lo[2:4], hi[2:4]) if cfg.vehicles > 1 else (lo[:2], hi[:2])
    return (lo[:2], hi[:2]), b2


class SeparableTrainer:
    """One separable training run in ``out_dir`` (see the module doc)."""

    def __init__(self, cfg: TrainConfig, oracle: Oracle | None, out_dir: Path, command: str = "",
                 overwrite: bool = False):
        if oracle is None:
            raise ValueError("the separable form trains against the pair MILPs: --no-verify is not supported")
        self.cfg, self.oracle, self.out_dir, self.command = cfg, oracle, Path(out_dir), command
        self.overwrite = overwrite
        self.final_verified = False
        self.lead_decay = cfg.separable.decay if cfg.separable.lead_decay is None else cfg.separable.lead_decay
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        sep = cfg.separable
        self.V = SeparableV(cfg.vehicles, cfg.nets.lyapunov_hidden or cfg.nets.hidden, sep.supply_hidden,
                            cfg.nets.negative_slope, sep.decay)
        self.pi = build_controller(cfg)
        if cfg.nets.init == "linear":
            modal_start(cfg, self.V, self.pi)
        self.nets = _Nets(self.V, self.pi)
        self.extra = extra_terms(cfg, self.rng)
        self.dyn = PlatoonDynamics(cfg.vehicles, cfg.dt)
        params = list(self.V.parameters()) + (list(self.pi.parameters()) if sep.train_controller else [])
        self.opt = torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.losses.weight_decay)
        self.B1, self.B = vehicle_boxes(cfg)
        self.D: list[np.ndarray] = []  # (4,) points (y, z); y = nan for vehicle 1

    # -- losses -------------------------------------------------------------------------------------
    def pair_values(self, Y: torch.Tensor | None, Z: torch.Tensor, q: float) -> torch.Tensor:
        """``g(y, z) - h(y) + q h(z)`` (batch,); Y None: the leader."""
        dt, eps2 = self.cfg.dt, self.cfg.eps2
        uz = self.pi(Z)
        uy = torch.zeros_like(uz) if Y is None else self.pi(Y)
        nxt = torch.stack([Z[:, 0] + dt * Z[:, 1], Z[:, 1] + dt * (uy - uz)], dim=1)
        value = self.V.w(nxt) - (1.0 - eps2) * self.V.w(Z) + q * self.V.supply(Z)
        return value if Y is None else value - self.V.supply(Y)

    def _hinge(self, value: torch.Tensor, norm: torch.Tensor) -> torch.Tensor:
        margin = self.cfg.separable.pair_margin
        return (torch.relu(value + margin * norm) / norm.clamp_min(1e-9)).mean()

    def loss(self, batch: int) -> torch.Tensor:
        """The pair loss over the three pair kinds and D, the supply and positivity hinges, L_pi."""
        q, ql = self.cfg.separable.decay, self.lead_decay
        rng = self.rng
        z1 = tensor(rng.uniform(*self.B1, size=(batch, 2)))
        y2, z2 = tensor(rng.uniform(*self.B1, size=(batch, 2))), tensor(rng.uniform(*self.B, size=(batch, 2)))
        y3, z3 = tensor(rng.uniform(*self.B, size=(batch, 2))), tensor(rng.uniform(*self.B, size=(batch, 2)))
        n1 = z1.abs().sum(1)
        total = self._hinge(self.pair_values(None, z1, ql), n1)
        total = total + self._hinge(self.pair_values(y2, z2, ql), y2.abs().sum(1) + z2.abs().sum(1))
        total = total + self._hinge(self.pair_values(y3, z3, q), y3.abs().sum(1) + z3.abs().sum(1))
        if self.D:
            P = np.asarray([self.D[i] for i in rng.integers(0, len(self.D), size=batch)])
            lead = np.isnan(P[:, 0])
            if lead.any():
                Z = tensor(P[lead, 2:])
                total = total + self._hinge(self.pair_values(None, Z, ql), Z.abs().sum(1))
            if (~lead).any():
                Y, Z = tensor(P[~lead, :2]), tensor(P[~lead, 2:])
                total = total + self._hinge(self.pair_values(Y, Z, q), Y.abs().sum(1) + Z.abs().sum(1))
        zs = torch.cat([z1, z3])
        norm = zs.abs().sum(1)
        total = total + (torch.relu(-self.V.supply(zs)) / norm).mean()
        total = total + (torch.relu(self.cfg.eps1 * norm - self.V.w(zs)) / norm).mean()
        lc = self.cfg.losses
        if lc.guide_weight > 0:
            lo, hi = np.asarray(self.cfg.box_lower), np.asarray(self.cfg.box_upper)
            X = tensor(rng.uniform(lo, hi, (8, lo.size)))
            total = total + lc.guide_weight * guide_loss(self.pi, self.dyn, X, lc)
        for term in self.extra:
            total = total + term(self.nets)  # type: ignore[arg-type]
        return total

    # -- certificates -------------------------------------------------------------------------------
    def document(self, vehicles: int, weights: np.ndarray, eps1: float) -> dict:
        """The current networks as a separable document for ``vehicles`` on the config's box."""
        act = self.cfg.nets.negative_slope
        w_layers = [{"weight": W.tolist(), "bias": None} for W, _ in self.V.W.arrays()]
        h_layers = [{"weight": W.tolist(), "bias": None} for W, _ in self.V.h.arrays()]
        ctrl_layers = [{"weight": W.tolist(), "bias": None if b is None else b.tolist()} for W, b in self.pi.arrays()]
        u = self.cfg.nets.u_max
        controller = {"activation": {"kind": "leaky_relu", "negative_slope": act}, "layers": ctrl_layers,
                      "output_bounds": {"lower": [-u], "upper": [u]}}
        box = (list(self.B1[0]) + list(self.B[0]), list(self.B1[1]) + list(self.B[1]))
        return separable_doc(vehicles, w_layers, h_layers, weights, controller, box, eps1, self.cfg.eps2, slope=act)

    def _absorb(self, report) -> int:
        """Worst points of failed parts (and neighbourhoods) into D; returns how many parts failed."""
        failed = 0
        worst: list[str] = []
        width = np.concatenate([self.B[1] - self.B[0]] * 2)
        for cond in report.conditions.values():
            for part in cond.parts or []:
                if part.status is Status.VERIFIED or part.worst_z is None or part.kind != "pair":
                    continue
                failed += 1
                worst.append(f"{part.name}: {part.worst_value:.3g}")
                y = [np.nan, np.nan] if part.worst_y is None else part.worst_y
                p = np.asarray(list(y) + list(part.worst_z))
                self.D.append(p)
                for _ in range(self.cfg.neighbourhood):
                    jitter = p + self.rng.uniform(-1, 1, 4) * self.cfg.neighbourhood_radius * width
                    self.D.append(jitter)
        self.D = self.D[-self.cfg.dataset_max:]
        if worst:
            log.info("worst values of the failed pair MILPs: %s", "; ".join(worst))
        return failed

    def run(self) -> tuple[bool, Path | None]:
        """Train until the probe is verified or ``episodes`` run out; returns (certified, checkpoint)."""
        cfg, sep = self.cfg, self.cfg.separable
        started = time.perf_counter()
        prepare_run_dir(self.out_dir, self.overwrite)
        probe_c = self.probe_weights()
        for episode in range(1, cfg.episodes + 1):
            steps = 0 if episode == 1 else cfg.inner_steps
            for _ in range(steps):
                self.opt.zero_grad()
                loss = self.loss(cfg.batch // 4)
                loss.backward()
                self.opt.step()
            doc = self.document(PROBE_VEHICLES, probe_c, cfg.eps1 * float(probe_c[-1]) * 1e-3)
            answer = self.oracle.verify(Certificate.model_validate(doc))
            if answer.report is None:
                log.warning("episode %d: the oracle gave no answer (%s)", episode, answer.error)
                continue
            dec = answer.report.conditions.get("decrease")
            if dec is not None and dec.status is Status.VERIFIED:
                log.info("episode %d: pair conditions proven at q = %g (%.1f s)", episode, sep.decay,
                         time.perf_counter() - started)
                path = self._final(episode, time.perf_counter() - started)
                return self.final_verified, path
            failed = self._absorb(answer.report)
            log.info("episode %d: %d pair MILPs failed; D has %d points (%.1f s)", episode, failed, len(self.D),
                     time.perf_counter() - started)
        return False, None

    def probe_weights(self) -> np.ndarray:
        """``c`` of the probe: ``q_1 = q_2 = lead_decay``, ``q_3 = decay``."""
        ql, q = self.lead_decay, self.cfg.separable.decay
        return np.array([1.0, ql, ql * ql, ql * ql * q])

    def _final(self, episode: int, wall_s: float) -> Path:
        """Write the N-vehicle certificate at the trained decays (just proven), then certify larger decays
        by bisection from them (8 steps per pair group) and write it again with them."""
        cfg = self.cfg
        probe = Certificate.model_validate(self.document(PROBE_VEHICLES, self.probe_weights(), 1e-9))
        # the groups that stand for vehicles of the N-vehicle certificate (not the probe's last vehicle)
        groups_probe = [p for p in plan_parts(probe) if p.kind == "pair" and p.vehicles != (PROBE_VEHICLES,)]
        path = self._write({p.vehicles: p.q for p in groups_probe}, episode, wall_s)
        log.info("wrote %s at the trained decays; certifying larger ones", path)
        options = VerifyOptions.of(workers=cfg.oracle.workers)
        decays = {p.vehicles: certified_decay(probe, p, options, steps=8, lo=p.q) for p in groups_probe}
        path = self._write(decays, episode, wall_s)
        log.info("certified decays %s; wrote %s", decays, path)
        return path

    def _write(self, decays: dict[tuple[int, ...], float], episode: int, wall_s: float) -> Path:
        """The N-vehicle certificate with ``c_{i+1} = 0.98 Q_i c_i`` (the followers share the probe's
        last group), eps1 at half the proven positivity limit, verified by the oracle before it is written
        (``metadata.verified``)."""
        cfg = self.cfg
        by_vehicle = {i: q for members, q in decays.items() for i in members}
        groups = {(i,): by_vehicle[min(i, FOLLOWER)] for i in range(1, cfg.vehicles + 1)}
        c = weights_from_decays(cfg.vehicles, groups, 0.02)
        doc = self.document(cfg.vehicles, c, 1e-9)
        doc["eps1"] = positivity_eps1(doc)
        answer = self.oracle.verify(Certificate.model_validate(doc))
        doc["metadata"] = {"trainer": {"command": self.command, "config": cfg.as_dict(), "episode": episode,
                                       "wall_time_s": wall_s},
                           "separable": {"certified_decays": {",".join(map(str, v)): q for v, q in decays.items()},
                                         "margin": 0.02},
                           "verified": answer.verified}
        self.final_verified = answer.verified
        if not answer.verified:
            log.warning("the %d-vehicle certificate was not verified (%s)", cfg.vehicles, answer.error or "see report")
        return write_checkpoint(self.out_dir, certificate_to_json(Certificate.model_validate(doc)), answer.verified)
