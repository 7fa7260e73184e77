"""The separable form of V (``--lyapunov-form separable``, issue 13) as the ``Form`` of ``trainer.run.loop``:
W, h and pi trained on the pair conditions of a separable certificate, with the pair MILPs as the oracle.

Training does not depend on N: the pair conditions involve one vehicle and its predecessor, so the
oracle is asked about a 4-vehicle probe (its parts are every distinct pair MILP of the paper's box:
vehicle 1, vehicle 2, the followers) and the final certificate is written for ``--vehicles`` N.

Per episode (the loop calls these in turn):

1. ``train``: ``inner_steps`` optimiser steps (none in episode 1) on the pair loss
   (``trainer.forms.separable_nets.PairLoss``: random points of the boxes, D, the supply and positivity
   hinges, L_pi on the N-vehicle platoon, the extra terms of ``learner.extra_terms``);
2. ``check``: the probe certificate with weights ``c_{i+1} = q_i c_i`` (``q = --decay`` for the
   followers, ``--lead-decay`` for vehicles 1 and 2) goes to the oracle (in-process or
   ``--verifier-url``; ``verifier.strategies.compositional.milps``); with ``--no-verify`` instead every part of its
   proof
   is sampled in float64 (``trainer.separable.sampled_parts``: falsifies, never proves); the probe is
   proven when its decrease condition is;
3. ``certify`` (proven): certify the largest decays by bisection (``trainer.separable.certified_decay``)
   and write ``DIR/checkpoint.json`` for N vehicles (weights ``c_{i+1} = (1 - --weight-margin) Q_i
   c_i``), the run is finished; ``learn`` (otherwise): the worst points (y, z) of the failed pair parts
   (MILP or sampled), and a neighbourhood of each, into D.

When the episodes run out without a proof (always, with ``--no-verify``), ``write_final`` writes the last
networks with ``metadata.verified = false`` and ``metadata.checks`` saying what was and was not checked.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from trainer.config import TrainConfig
from trainer.forms.form_types import Certified, Episode, Training
from trainer.forms.separable_nets import PairLoss, SeparableNets, SeparableV, impulse_start, modal_start
from trainer.forms.separable_state import KEYS, SeparableState
from trainer.forms.separable_writes import PROBE_VEHICLES, ProbeDocuments
from trainer.learning.learner import extra_terms
from trainer.learning.sampling import SAMPLE_SEED
from trainer.model.models import build_controller
from trainer.run.checkpoint import RunInfo
from trainer.run.oracle import Oracle, VerifierAnswer
from trainer.run.outcome import CheckStatus, ConditionOutcome
from trainer.run.state import Counters
from trainer.separable import SampledPart, sampled_parts
from verifier.model.certificate import Certificate
from verifier.results import Status, VerificationReport

log = logging.getLogger(__name__)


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


@dataclass(frozen=True)
class ProbeCheck:
    """What the probe's check found: positivity and decrease outcomes (the verifier's, ``skipped`` with
    the worst sampled values, or ``unavailable``), the verdict (the decrease condition proven), the
    verifier's ``answer`` (None: sampled) and the sampled ``parts`` (``--no-verify``)."""

    positivity: ConditionOutcome
    decrease: ConditionOutcome
    verified: bool = False
    answer: VerifierAnswer | None = None
    parts: tuple[SampledPart, ...] = ()
    note: str = ""

    @property
    def unavailable(self) -> bool:
        """True when the verifier was asked and gave no answer."""
        return self.answer is not None and self.answer.report is None

    @property
    def verifier_s(self) -> float:
        return 0.0 if self.answer is None else self.answer.elapsed_s


class SeparableForm:
    """W, h and pi trained on the pair conditions (module doc); ``oracle`` None: ``--no-verify`` (sampled
    checks only, nothing claimed).  ``start``: apply ``cfg.nets.init``."""

    KEYS = KEYS

    def __init__(self, cfg: TrainConfig, oracle: Oracle | None, out_dir: Path, info: RunInfo, start: bool):
        self.cfg, self.oracle, self.out_dir = cfg, oracle, out_dir
        sep = cfg.separable
        self.lead_decay = sep.decay if sep.lead_decay is None else sep.lead_decay
        self.state = SeparableState(np.random.default_rng(cfg.seed))
        self.V = SeparableV(cfg.vehicles, cfg.nets.lyapunov_hidden or cfg.nets.hidden, sep.supply_hidden,
                            cfg.nets.negative_slope, sep.decay)
        self.pi = build_controller(cfg)
        if start and cfg.nets.init == "linear":
            (impulse_start if sep.storage == "impulse" else modal_start)(cfg, self.V, self.pi)
        nets = SeparableNets(self.V, self.pi)
        self.loss = PairLoss(cfg, nets, self.state.rng, self.lead_decay, extra_terms(cfg, self.state.rng))
        params = list(self.V.parameters()) + (list(self.pi.parameters()) if sep.train_controller else [])
        self.opt = torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.losses.weight_decay)
        self.docs = ProbeDocuments(cfg, self.V, self.pi, oracle, out_dir, info.command, self.lead_decay)

    # -- what the loop reads -------------------------------------------------------------------------
    @property
    def finished(self) -> bool:
        return self.state.done

    @property
    def certified_scale(self) -> float:
        return 1.0 if self.state.done and self.state.final_verified else 0.0

    @property
    def episode_certified(self) -> int | None:
        return None

    @property
    def dataset_size(self) -> int:
        return len(self.state.D)

    def state_dict(self, counters: Counters) -> dict[str, Any]:
        return self.state.to_dict(self.cfg, counters, self.V, self.pi, self.opt)

    def load_state_dict(self, data: dict[str, Any]) -> Counters:
        return self.state.load(data, self.out_dir, self.V, self.pi, self.opt)

    # -- an episode ----------------------------------------------------------------------------------
    def train(self, episode: Episode) -> Training:
        """``inner_steps`` Adam steps on the pair loss (none in episode 1: the start is checked first)."""
        losses, guides = [], []
        for _ in range(0 if episode.number == 1 else self.cfg.inner_steps):
            self.opt.zero_grad()
            loss, guide = self.loss(self.state.D, self.cfg.batch // 4)
            loss.backward()
            self.opt.step()
            losses.append(float(loss.detach()))
            guides.append(guide)
        return Training(1.0, "pairs", len(losses), float(np.mean(losses)) if losses else 0.0,
                        float(np.mean(guides)) if guides else 0.0)

    def check(self, episode: Episode) -> ProbeCheck:
        """The probe through ``episode.ask``, or (``--no-verify``) every part of its proof sampled."""
        probe_c = self.docs.probe_weights()
        cert = Certificate.model_validate(
            self.docs.document(PROBE_VEHICLES, probe_c, self.cfg.eps1 * float(probe_c[-1]) * 1e-3))
        if episode.ask is None:
            return self._sampled(cert, episode.number)
        answer = episode.ask(cert)
        if answer.report is None:
            none = ConditionOutcome(CheckStatus.UNAVAILABLE)
            self.state.last_parts = {}
            log.warning("episode %d: the oracle gave no answer (%s)", episode.number, answer.error)
            return ProbeCheck(none, none, answer=answer, note=f"the oracle gave no answer ({answer.error[:200]})")
        conds = answer.report.conditions
        pos = ConditionOutcome.from_result(conds.get("positivity"))
        dec = ConditionOutcome.from_result(conds.get("decrease"))
        return ProbeCheck(pos, dec, dec.status is Status.VERIFIED, answer)

    def _sampled(self, cert: Certificate, episode: int) -> ProbeCheck:
        """``--no-verify``: every part of the probe's proof sampled in float64; (positivity, decrease)
        ``skipped``, with the worst sampled values."""
        rng = np.random.default_rng(self.cfg.seed * SAMPLE_SEED + episode)
        parts = sampled_parts(cert, self.cfg.sampled_checks, rng)
        bad = [p.name for p in parts if p.violated]
        pos = max(p.value for p in parts if p.kind == "positivity")
        dec = max(p.value for p in parts if p.kind != "positivity")
        note = "no verifier: sampled " + (f"violations in {', '.join(bad)}" if bad else "check passed")
        return ProbeCheck(ConditionOutcome(CheckStatus.SKIPPED, pos), ConditionOutcome(CheckStatus.SKIPPED, dec),
                          parts=tuple(parts), note=note)

    def certify(self, episode: Episode, check: ProbeCheck) -> Certified:
        """The probe is proven: write the N-vehicle certificate (``ProbeDocuments.final``); finished."""
        q = self.cfg.separable.decay
        log.info("episode %d: pair conditions proven at q = %g (%.1f s)", episode.number, q, episode.wall_s())
        st = self.state
        st.checkpoint, st.final_verified = self.docs.final(episode.number, episode.wall_s())
        st.done = True
        what = "verified" if st.final_verified else "NOT verified"
        return Certified(True, f"pair conditions proven at q = {q:g}; the {self.cfg.vehicles}-vehicle certificate "
                               f"{what}")

    def learn(self, check: ProbeCheck) -> str:
        """The worst points of the failed pair parts (MILP or sampled) and their neighbourhoods into D; the
        note of a failed MILP check (how many pair MILPs failed and why)."""
        if check.answer is None:
            for p in check.parts:
                if p.kind == "pair" and p.violated:
                    self._add_point(p.y, p.z)
            self.state.D = self.state.D[-self.cfg.dataset_max:]
            return ""
        assert check.answer.report is not None
        failed = self._absorb(check.answer.report)
        return failed_note(failed, check.answer.report)

    def rollback(self) -> int | None:
        """Nothing to go back to: a proven probe finishes the run."""
        return None

    def _add_point(self, y: np.ndarray | None, z: np.ndarray) -> None:
        """A pair counterexample (y None: vehicle 1) and ``neighbourhood`` jittered copies into D."""
        st, B = self.state, self.loss.B
        p = np.asarray(([np.nan, np.nan] if y is None else list(y)) + list(z), dtype=np.float64)
        width = np.concatenate([B[1] - B[0]] * 2)
        st.D.append(p)
        for _ in range(self.cfg.neighbourhood):
            st.D.append(p + st.rng.uniform(-1, 1, 4) * self.cfg.neighbourhood_radius * width)

    def _absorb(self, report: VerificationReport) -> int:
        """Worst points of failed pair parts (and neighbourhoods) into D; returns how many parts failed."""
        st = self.state
        failed = 0
        worst: list[str] = []
        st.last_parts = {}
        for name, cond in report.conditions.items():
            if not cond.parts and cond.status is Status.VIOLATED and cond.counterexample is not None:
                # refuted before any part MILP (the attack, issue 19): every vehicle pair of the state joins D
                st.last_parts[f"{name} (counterexample before the parts)"] = cond.status.value
                x = np.asarray(cond.counterexample, dtype=np.float64).reshape(-1, 2)
                if name == "decrease":
                    failed += 1
                    worst.append(f"{name}: {cond.max_violation:.3g}")
                    for i in range(x.shape[0]):
                        if np.any(x[i]):
                            self._add_point(None if i == 0 else x[i - 1], x[i])
            for part in cond.parts or []:
                st.last_parts[part.name] = part.status.value
                if part.status is Status.VERIFIED or part.worst_z is None or part.kind != "pair":
                    continue
                failed += 1
                worst.append(f"{part.name}: {part.worst_value:.3g}")
                self._add_point(part.worst_y, np.asarray(part.worst_z))
        st.D = st.D[-self.cfg.dataset_max:]
        if worst:
            log.debug("worst values of the failed pair MILPs: %s", "; ".join(worst))
        return failed

    def write_final(self, counters: Counters, paused: bool) -> Path | None:
        """A finished run's certificate is written already, a paused run writes nothing; otherwise the
        last networks, unverified (``ProbeDocuments.unverified``)."""
        st = self.state
        if not st.done and not paused:
            st.checkpoint = self.docs.unverified(counters.episode, counters.elapsed_s, st.last_parts)
        return st.checkpoint
