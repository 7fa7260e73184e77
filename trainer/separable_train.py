"""``python -m trainer --lyapunov-form separable``: train W, h and pi on the pair conditions of a separable
certificate (issue 13), with the pair MILPs as the oracle.

Training does not depend on N: the pair conditions involve one vehicle and its predecessor, so the
oracle is asked about a 4-vehicle probe (its parts are every distinct pair MILP of the paper's box:
vehicle 1, vehicle 2, the followers) and the final certificate is written for ``--vehicles`` N.

Per episode:

1. ``inner_steps`` optimiser steps on the pair loss (below) over random points of the boxes, the
   counterexample set D, the supply and positivity hinges, and the guide loss L_pi on the N-vehicle
   platoon (plus the extra terms of ``learner.extra_terms``, e.g. a long-platoon guide);
2. the probe certificate with weights ``c_{i+1} = q_i c_i`` (``q = --decay`` for the followers,
   ``--lead-decay`` for vehicles 1 and 2) goes to the oracle
   (in-process or ``--verifier-url``; ``verifier.compositional``); with ``--no-verify`` instead every part
   of its proof is sampled in float64 (``trainer.separable.sampled_parts``: falsifies, never proves);
3. verified: certify the largest decays by bisection (``trainer.separable.certified_decay``) and write
   ``DIR/checkpoint.json`` for N vehicles (weights ``c_{i+1} = (1 - --weight-margin) Q_i c_i``);
   otherwise the worst points (y, z) of the failed pair parts (MILP or sampled), and a neighbourhood of
   each, go to D.

After every episode a row goes to ``DIR/history.csv`` (the monolithic form's columns: ``pos``/``dec`` are
the probe's positivity and decrease conditions) and the state to ``DIR/state.pt``
(``trainer.separable_state``), so ``--resume`` continues the run and, with the same seed, gives the
weights an uninterrupted run gives.  When the episodes run out without a proof (always, with
``--no-verify``), the last networks are written with ``metadata.verified = false`` and
``metadata.checks`` saying what was and was not checked.

The pair loss at a point (y, z) is ``relu(g(y, z) - h(y) + q h(z) + margin ||(y, z)||_1) / ||(y, z)||_1``
with ``g(y, z) = W(A z + B (pi(y) - pi(z))) - (1 - eps2) W(z)`` (vehicle 1: y = 0 and h(y) = 0).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from trainer.checkpoint import prepare_run_dir, write_checkpoint
from trainer.config import TrainConfig
from trainer.dynamics import PlatoonDynamics
from trainer.history import EpisodeRecord, append_row, plot, truncate
from trainer.impulse_storage import impulse_storage
from trainer.learner import extra_terms, tensor
from trainer.linear_init import controller_layers, lyapunov_layers
from trainer.losses import guide_loss
from trainer.models import DTYPE, ControllerNet, LeakyMLP, build_controller
from trainer.oracle import Oracle, VerifierAnswer, await_verifier
from trainer.outcome import CheckStatus, ConditionOutcome
from trainer.separable import (
    SampledPart,
    certified_decay,
    positivity_eps1,
    sampled_eps1,
    sampled_parts,
    separable_doc,
    weights_from_decays,
)
from trainer.separable_state import FORM, load_separable_state
from trainer.state import STATE_FILE, save_state
from verifier.certificate import Certificate
from verifier.certificate_io import certificate_to_json
from verifier.known_cases import modal_transform
from verifier.options import VerifyOptions
from verifier.results import Status, VerificationReport
from verifier.separable_problem import SeparableProblem
from verifier.string_ceiling import q_star

log = logging.getLogger(__name__)

PROBE_VEHICLES = 4
"""The oracle's platoon: vehicle 1, vehicle 2 (its predecessor has vehicle 1's box), vehicle 3 (the
followers' pair, at the trained decay) and vehicle 4 (the last, q = 0): every distinct pair MILP."""
FOLLOWER = 3
"""The probe vehicle whose pair MILP stands for vehicles 3..N of the N-vehicle certificate."""
HISTORY_FILE = "history.csv"
SAMPLE_SEED = 100003
"""The sampled checks of episode k draw from ``default_rng(seed * SAMPLE_SEED + k)`` (not the training RNG)."""

ProgressFn = Callable[[EpisodeRecord], None]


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


def vehicle_boxes(cfg: TrainConfig) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """Vehicle 1's box and the followers' (vehicle 2's; all followers must share it)."""
    lo, hi = np.asarray(cfg.box_lower), np.asarray(cfg.box_upper)
    if cfg.vehicles > 2 and not (np.all(lo[2:] == np.tile(lo[2:4], cfg.vehicles - 1))
                                 and np.all(hi[2:] == np.tile(hi[2:4], cfg.vehicles - 1))):
        raise ValueError("the separable form needs vehicles 2..N to share one box")
    b2 = (lo[2:4], hi[2:4]) if cfg.vehicles > 1 else (lo[:2], hi[:2])
    return (lo[:2], hi[:2]), b2


@dataclass(frozen=True)
class SeparableResult:
    """``certified``: the N-vehicle certificate in ``checkpoint`` is verified; ``episodes``: episodes run
    (resumed ones included); ``wall_s``: their wall seconds; ``checkpoint``: the file last written
    (``checkpoint.json``, or ``checkpoint.unverified.json`` beside a verified one)."""

    certified: bool
    episodes: int
    wall_s: float
    checkpoint: Path | None
    stopped: str = ""  # why the run paused (the verifier gave no answer): continue it with --resume
    interrupted: bool = False  # Ctrl-C: ``episodes`` is the last saved one; the figure is drawn


def failed_note(failed: int, report: VerificationReport) -> str:
    """The history note (and progress line) of a probe that was not proven: how many pair MILPs failed
    and why, e.g. ``2 pair MILPs failed (vehicle 2: unknown, time limit; vehicle 3: violated)``."""
    why = []
    for cond in report.conditions.values():
        for part in cond.parts or []:
            if part.status is not Status.VERIFIED:
                limit = ", time limit" if "time limit" in part.message else ""
                why.append(f"{part.name}: {part.status.value}{limit}")
        if cond.status is Status.UNKNOWN and not cond.parts and cond.ran_out == "time_limit":
            why.append("time limit reached")
    shown = "; ".join(why[:3]) + ("; ..." if len(why) > 3 else "")
    return f"{failed} pair MILPs failed" + (f" ({shown})" if shown else "")


class SeparableTrainer:
    """One separable training run in ``out_dir`` (see the module doc); ``oracle`` None: ``--no-verify``
    (sampled checks only, nothing claimed).  ``overwrite``: a fresh run may replace another run's files
    (never a verified ``checkpoint.json`` by an unverified one); ``progress``: called with each episode's
    ``EpisodeRecord`` (the CLI's ``ProgressDisplay``)."""

    def __init__(self, cfg: TrainConfig, oracle: Oracle | None, out_dir: Path, command: str = "",
                 overwrite: bool = False, progress: ProgressFn | None = None,
                 sleep: Callable[[float], None] = time.sleep):
        if cfg.nets.lyapunov_form != "separable":
            raise ValueError(f"the separable trainer needs --lyapunov-form separable, not {cfg.nets.lyapunov_form}")
        self.cfg, self.oracle, self.out_dir, self.command = cfg, oracle, Path(out_dir), command
        self.overwrite, self.progress = overwrite, progress
        self._sleep = sleep
        self.stopped = ""  # set when the verifier gave no answer: the run pauses (exit 4), state saved
        self.episode, self.elapsed_s = 0, 0.0
        self.done = False  # the probe was proven and the N-vehicle certificate written
        self.final_verified = False
        self.checkpoint: Path | None = None
        self.last_parts: dict[str, str] = {}  # the latest probe answer: part name -> status
        self.last_guide = 0.0
        self.lead_decay = cfg.separable.decay if cfg.separable.lead_decay is None else cfg.separable.lead_decay
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        sep = cfg.separable
        self.V = SeparableV(cfg.vehicles, cfg.nets.lyapunov_hidden or cfg.nets.hidden, sep.supply_hidden,
                            cfg.nets.negative_slope, sep.decay)
        self.pi = build_controller(cfg)
        if cfg.nets.init == "linear":
            (impulse_start if sep.storage == "impulse" else modal_start)(cfg, self.V, self.pi)
        self.nets = _Nets(self.V, self.pi)
        self.extra = extra_terms(cfg, self.rng)
        self.dyn = PlatoonDynamics(cfg.vehicles, cfg.dt)
        params = list(self.V.parameters()) + (list(self.pi.parameters()) if sep.train_controller else [])
        self.opt = torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.losses.weight_decay)
        self.B1, self.B = vehicle_boxes(cfg)
        self.D: list[np.ndarray] = []  # (4,) points (y, z); y = nan for vehicle 1

    # -- the state file -----------------------------------------------------------------------------
    @classmethod
    def resume(cls, out_dir: Path, oracle: Oracle | None, command: str = "", progress: ProgressFn | None = None,
               config: TrainConfig | None = None) -> SeparableTrainer:
        """The run of ``out_dir/state.pt`` (``trainer.separable_state``), with its saved configuration or
        ``config`` (the CLI's: other ``--episodes`` or verifier options); history rows past the saved
        episode are dropped.  FileNotFoundError / ValueError (one line) for a missing, unreadable or
        monolithic state."""
        out_dir = Path(out_dir)
        data = load_separable_state(out_dir)
        try:
            saved = TrainConfig.from_dict(data["config"])
        except (TypeError, ValueError, KeyError) as exc:
            raise ValueError(f"{out_dir / STATE_FILE}: its configuration cannot be read ({exc})") from None
        trainer = cls(saved if config is None else config, oracle, out_dir, command, progress=progress)
        trainer._restore(data)
        truncate(out_dir / HISTORY_FILE, trainer.episode)
        log.info("resumed %s at episode %d (%d points in D)", out_dir, trainer.episode, len(trainer.D))
        return trainer

    def state(self) -> dict[str, Any]:
        """The ``state.pt`` layout of ``trainer.separable_state``."""
        return {
            "form": FORM, "config": self.cfg.as_dict(), "W": self.V.state_dict(), "pi": self.pi.state_dict(),
            "opt": self.opt.state_dict(), "episode": self.episode, "elapsed_s": self.elapsed_s,
            "D": [p.tolist() for p in self.D], "np_rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(), "done": self.done, "final_verified": self.final_verified,
            "checkpoint": None if self.checkpoint is None else self.checkpoint.name, "last_parts": self.last_parts,
        }

    def _restore(self, data: dict[str, Any]) -> None:
        """Inverse of ``state`` (networks, optimiser, D, both RNGs, bookkeeping)."""
        try:
            self.V.load_state_dict(data["W"])
            self.pi.load_state_dict(data["pi"])
            self.opt.load_state_dict(data["opt"])
            self.rng.bit_generator.state = data["np_rng"]
            torch.set_rng_state(data["torch_rng"])
        except (RuntimeError, ValueError, TypeError, KeyError) as exc:
            reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise ValueError(f"{self.out_dir / STATE_FILE}: the saved networks do not fit its configuration "
                             f"({reason})") from None
        self.episode, self.elapsed_s = int(data["episode"]), float(data["elapsed_s"])
        self.D = [np.asarray(p, dtype=np.float64) for p in data["D"]]
        self.done, self.final_verified = bool(data["done"]), bool(data["final_verified"])
        self.checkpoint = None if data["checkpoint"] is None else self.out_dir / data["checkpoint"]
        self.last_parts = dict(data.get("last_parts", {}))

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
        self.last_guide = 0.0
        if lc.guide_weight > 0:
            lo, hi = np.asarray(self.cfg.box_lower), np.asarray(self.cfg.box_upper)
            X = tensor(rng.uniform(lo, hi, (8, lo.size)))
            guide = lc.guide_weight * guide_loss(self.pi, self.dyn, X, lc)
            self.last_guide = float(guide.detach())
            total = total + guide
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


    def probe_weights(self) -> np.ndarray:
        """``c`` of the probe: ``q_1 = q_2 = lead_decay``, ``q_3 = decay``."""
        ql, q = self.lead_decay, self.cfg.separable.decay
        return np.array([1.0, ql, ql * ql, ql * ql * q])

    # -- an episode ---------------------------------------------------------------------------------
    def _add_point(self, y: np.ndarray | None, z: np.ndarray) -> None:
        """A pair counterexample (y None: vehicle 1) and ``neighbourhood`` jittered copies into D."""
        p = np.asarray(([np.nan, np.nan] if y is None else list(y)) + list(z), dtype=np.float64)
        width = np.concatenate([self.B[1] - self.B[0]] * 2)
        self.D.append(p)
        for _ in range(self.cfg.neighbourhood):
            self.D.append(p + self.rng.uniform(-1, 1, 4) * self.cfg.neighbourhood_radius * width)

    def _absorb(self, report: VerificationReport) -> int:
        """Worst points of failed pair parts (and neighbourhoods) into D; returns how many parts failed."""
        failed = 0
        worst: list[str] = []
        self.last_parts = {}
        for name, cond in report.conditions.items():
            if not cond.parts and cond.status is Status.VIOLATED and cond.counterexample is not None:
                # refuted before any part MILP (the attack, issue 19): every vehicle pair of the state joins D
                self.last_parts[f"{name} (counterexample before the parts)"] = cond.status.value
                x = np.asarray(cond.counterexample, dtype=np.float64).reshape(-1, 2)
                if name == "decrease":
                    failed += 1
                    worst.append(f"{name}: {cond.max_violation:.3g}")
                    for i in range(x.shape[0]):
                        if np.any(x[i]):
                            self._add_point(None if i == 0 else x[i - 1], x[i])
            for part in cond.parts or []:
                self.last_parts[part.name] = part.status.value
                if part.status is Status.VERIFIED or part.worst_z is None or part.kind != "pair":
                    continue
                failed += 1
                worst.append(f"{part.name}: {part.worst_value:.3g}")
                self._add_point(part.worst_y, np.asarray(part.worst_z))
        self.D = self.D[-self.cfg.dataset_max:]
        if worst:
            log.debug("worst values of the failed pair MILPs: %s", "; ".join(worst))
        return failed

    def _sampled(self, cert: Certificate) -> tuple[ConditionOutcome, ConditionOutcome, str]:
        """``--no-verify``: every part of the probe's proof sampled in float64; the violating pair points
        go to D.  (positivity, decrease) outcomes (``skipped``, with the worst sampled values) and a note."""
        rng = np.random.default_rng(self.cfg.seed * SAMPLE_SEED + self.episode)
        parts = sampled_parts(cert, self.cfg.sampled_checks, rng)
        for p in parts:
            if p.kind == "pair" and p.violated:
                self._add_point(p.y, p.z)
        self.D = self.D[-self.cfg.dataset_max:]
        bad = [p.name for p in parts if p.violated]
        pos = max(p.value for p in parts if p.kind == "positivity")
        dec = max(p.value for p in parts if p.kind != "positivity")
        note = "no verifier: sampled " + (f"violations in {', '.join(bad)}" if bad else "check passed")
        return ConditionOutcome(CheckStatus.SKIPPED, pos), ConditionOutcome(CheckStatus.SKIPPED, dec), note

    def run_episode(self) -> EpisodeRecord:
        """One episode (module doc): train, check the probe, absorb its counterexamples or certify."""
        cfg = self.cfg
        t0 = time.perf_counter()
        self.episode += 1
        losses, guides = [], []
        for _ in range(0 if self.episode == 1 else cfg.inner_steps):
            self.opt.zero_grad()
            loss = self.loss(cfg.batch // 4)
            loss.backward()
            self.opt.step()
            losses.append(float(loss.detach()))
            guides.append(self.last_guide)
        train_s = time.perf_counter() - t0
        probe_c = self.probe_weights()
        cert = Certificate.model_validate(self.document(PROBE_VEHICLES, probe_c, cfg.eps1 * float(probe_c[-1]) * 1e-3))
        verifier_s, verified = 0.0, False
        if self.oracle is None:
            pos, dec, note = self._sampled(cert)
        else:
            answer = self.oracle.verify(cert)
            if answer.report is None and answer.transient:
                answer = await_verifier(self.oracle, cert, answer, cfg.oracle.outage_wait_s, self._sleep,
                                        self.episode)
            pos, dec, note, verified = self._answered(answer, t0)
            verifier_s = answer.elapsed_s
        self.elapsed_s += time.perf_counter() - t0
        log.debug("episode %d: %s; D has %d points", self.episode, note, len(self.D))
        return EpisodeRecord(
            episode=self.episode, box_scale=1.0, start="pairs", steps=len(losses),
            loss_v=float(np.mean(losses)) if losses else 0.0, loss_pi=float(np.mean(guides)) if guides else 0.0,
            dataset=len(self.D), pos_status=str(pos.status), pos_violation=pos.violation, pos_bound=pos.bound,
            dec_status=str(dec.status), dec_violation=dec.violation, dec_bound=dec.bound, verified=verified,
            verifier_s=round(verifier_s, 3), train_s=round(train_s, 3), wall_s=round(self.elapsed_s, 3), note=note,
        )

    def _answered(self, answer: VerifierAnswer, t0: float) -> tuple[ConditionOutcome, ConditionOutcome, str, bool]:
        """The oracle's answer on the probe: absorb its counterexamples, or (decrease proven) write the
        N-vehicle certificate.  (positivity, decrease, note, verified)."""
        if answer.report is None:
            none = ConditionOutcome(CheckStatus.UNAVAILABLE)
            self.last_parts = {}
            log.warning("episode %d: the oracle gave no answer (%s)", self.episode, answer.error)
            note = f"the oracle gave no answer ({answer.error[:200]})"
            if answer.transient:  # an outage is no failed verification: the run pauses, nothing is learnt
                self.stopped = (f"the verifier gave no answer in episode {self.episode} ({answer.error[:200]}); "
                                "the run is paused with its state saved: continue it with --resume")
                log.error("%s", self.stopped)
                note += " (verifier unavailable: not counted, run paused)"
            return none, none, note, False
        conds = answer.report.conditions
        pos = ConditionOutcome.from_result(conds.get("positivity"))
        dec = ConditionOutcome.from_result(conds.get("decrease"))
        if dec.status is Status.VERIFIED:
            q = self.cfg.separable.decay
            log.info("episode %d: pair conditions proven at q = %g (%.1f s)", self.episode, q,
                     self.elapsed_s + time.perf_counter() - t0)
            self.checkpoint = self._final(self.episode, self.elapsed_s + time.perf_counter() - t0)
            self.done = True
            what = "verified" if self.final_verified else "NOT verified"
            return pos, dec, f"pair conditions proven at q = {q:g}; the {self.cfg.vehicles}-vehicle certificate " \
                             f"{what}", True
        failed = self._absorb(answer.report)
        return pos, dec, failed_note(failed, answer.report), False

    # -- the outer loop -----------------------------------------------------------------------------
    def run(self) -> SeparableResult:
        """Episodes until the probe is proven or ``episodes`` have run (a resumed run goes on from its
        saved episode; a finished one stops at once); then the unverified last networks if no proof."""
        history = self.out_dir / HISTORY_FILE
        if self.episode == 0:
            prepare_run_dir(self.out_dir, self.overwrite)
        saved, interrupted = self.episode, False
        try:
            while not self.done and self.episode < self.cfg.episodes and not self.stopped:
                record = self.run_episode()
                append_row(history, record)
                save_state(self.out_dir, self.state())
                saved = self.episode
                if self.progress is not None:
                    self.progress(record)
        except KeyboardInterrupt:  # the state on disk is the last finished episode's; --resume goes on from it
            log.info("interrupted in episode %d; the state of episode %d is kept", self.episode, saved)
            interrupted = True
        if not self.done and not self.stopped and not interrupted:
            self.checkpoint = self._write_unverified()
        try:
            plot(history, self.out_dir / "verification.png")
        except Exception:  # the figure is a convenience; never lose a run over it
            log.exception("could not draw verification.png")
        return SeparableResult(self.done and self.final_verified, saved if interrupted else self.episode,
                               self.elapsed_s, self.checkpoint, self.stopped, interrupted)

    # -- the N-vehicle certificate ---------------------------------------------------------------
    def _final(self, episode: int, wall_s: float) -> Path:
        """Write the N-vehicle certificate at the trained decays (just proven), then certify larger decays
        by bisection from them (8 steps per pair group) and write it again with them."""
        cfg = self.cfg
        probe = SeparableProblem.from_certificate(
            Certificate.model_validate(self.document(PROBE_VEHICLES, self.probe_weights(), 1e-9)))
        # the groups that stand for vehicles of the N-vehicle certificate (not the probe's last vehicle)
        groups_probe = [p for p in probe.parts if p.kind == "pair" and p.vehicles != (PROBE_VEHICLES,)]
        path = self._write({p.vehicles: p.q for p in groups_probe}, episode, wall_s)
        log.info("wrote %s at the trained decays; certifying larger ones", path)
        options = VerifyOptions.of(workers=cfg.oracle.workers)
        decays = {p.vehicles: certified_decay(probe, p, options, steps=8, lo=p.q) for p in groups_probe}
        path = self._write(decays, episode, wall_s)
        log.info("certified decays %s; wrote %s", decays, path)
        return path

    def _write(self, decays: dict[tuple[int, ...], float], episode: int, wall_s: float) -> Path:
        """The N-vehicle certificate with ``c_{i+1} = (1 - weight_margin) Q_i c_i`` (the followers share the
        probe's last group), eps1 at half the proven positivity limit, verified by the oracle before it is
        written (``metadata.verified``)."""
        cfg = self.cfg
        by_vehicle = {i: q for members, q in decays.items() for i in members}
        groups = {(i,): by_vehicle[min(i, FOLLOWER)] for i in range(1, cfg.vehicles + 1)}
        margin = cfg.separable.weight_margin
        c = weights_from_decays(cfg.vehicles, groups, margin)
        doc = self.document(cfg.vehicles, c, 1e-9)
        doc["eps1"] = positivity_eps1(doc)
        assert self.oracle is not None  # only a proven probe comes here
        answer = self.oracle.verify(Certificate.model_validate(doc))
        doc["metadata"] = {"trainer": {"command": self.command, "config": cfg.as_dict(), "episode": episode,
                                       "wall_time_s": wall_s},
                           "separable": {"certified_decays": {",".join(map(str, v)): q for v, q in decays.items()},
                                         "margin": margin, "storage": cfg.separable.storage},
                           "verified": answer.verified}
        self.final_verified = answer.verified
        if not answer.verified:
            log.warning("the %d-vehicle certificate was not verified (%s)", cfg.vehicles, answer.error or "see report")
        return write_checkpoint(self.out_dir, certificate_to_json(Certificate.model_validate(doc)), answer.verified)

    def _write_unverified(self) -> Path:
        """The last networks as the N-vehicle certificate, ``metadata.verified = false``: weights from the
        trained decays (``c_{i+1} = q_i c_i``, nothing certified), eps1 at half the sampled positivity limit,
        and ``metadata.checks`` saying what was checked (sampled values of every part of the proof, the
        probe's last MILP answers if any) and what was not (no MILP proved anything for this file)."""
        cfg = self.cfg
        groups = {(i,): (self.lead_decay if i < FOLLOWER else cfg.separable.decay) for i in range(1, cfg.vehicles + 1)}
        c = weights_from_decays(cfg.vehicles, groups, 0.0)
        doc = self.document(cfg.vehicles, c, 0.0)
        rng = np.random.default_rng(cfg.seed * SAMPLE_SEED)
        doc["eps1"] = sampled_eps1(doc, cfg.sampled_checks, rng)
        parts: list[SampledPart] = sampled_parts(Certificate.model_validate(doc), cfg.sampled_checks, rng)
        if self.oracle is None:
            milp = "none: --no-verify (no MILP was solved; nothing is proven)"
        elif self.last_parts:
            milp = (f"the {PROBE_VEHICLES}-vehicle probe's parts at episode {self.episode} (not all proven): "
                    + ", ".join(f"{name} {status}" for name, status in self.last_parts.items())
                    + f"; this {cfg.vehicles}-vehicle certificate was not given to the verifier")
        else:
            milp = "none: the last probe got no answer from the verifier (nothing is proven)"
        doc["metadata"] = {
            "trainer": {"command": self.command, "config": cfg.as_dict(), "episode": self.episode,
                        "wall_time_s": self.elapsed_s},
            "separable": {"trained_decays": {"lead_decay": self.lead_decay, "decay": cfg.separable.decay},
                          "margin": 0.0},
            "checks": {
                "milp": milp,
                "sampled": {"points_per_part": cfg.sampled_checks,
                            "worst_values": {p.name: p.value for p in parts},
                            "violated": [p.name for p in parts if p.violated]},
                "eps1": "half the smallest sampled c_i W(z) / ||z||_1 (sampled, not proven)",
                "not_checked": "the claim itself: sampled values <= 0 prove nothing; verify this file with "
                               "python -m verifier verify",
            },
            "verified": False,
        }
        path = write_checkpoint(self.out_dir, certificate_to_json(Certificate.model_validate(doc)), verified=False)
        log.info("wrote %s (unverified: %s)", path, "sampled checks only" if self.oracle is None else "no proof")
        return path
