"""The network form of V (``--lyapunov-form l1`` or ``mlp``): the paper's Algorithm 1, as the ``Form`` of
``trainer.run.loop``.  Each job has its home: ``models.build`` (the networks), ``state.TrainState`` (what
changes between episodes), ``learner.Learner`` (losses, the inner loop, ``train(D)``, rollback),
``outcome`` (per-condition outcomes and the verdict rule), ``checkpoint`` (export, metadata, atomic
writes).

Per episode (the loop calls these in turn):

1. ``train``: the initial state is the verifier's latest worst-case counterexample (positivity and
   decrease take turns) or, when there is none, a random point of the current box; inner loop: simulate
   the closed loop from it with pi, one optimiser step per step on the loss assembly (L_V on the current
   state, a minibatch of D and random box points; L_pi; L_clamp), the state into D if it violates a
   condition at the trained margins;
2. ``check``: the certificate of the current box, a sampled float64 check first (a real violation found
   there saves the MILP call), then the verifier on both conditions;
3. ``certify`` (verified): save the certificate, keep the networks as the rollback anchor, grow the box
   (finished at the target; with ``jump_to_target`` the same networks are tried on the target box);
   ``learn`` (otherwise): the counterexamples and their neighbourhoods into D, ``train(D)`` on D plus
   random box points; ``rollback``: back to the anchor.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from trainer.config import TrainConfig
from trainer.forms.form_types import Certified, Episode, Training
from trainer.learning.learner import Learner, extra_terms
from trainer.learning.robust_claim import RobustTerm, robust_counterexamples, robust_note
from trainer.learning.sampling import SAMPLE_SEED, sampled_check
from trainer.model import models
from trainer.model.models import ControllerNet, LyapunovNet
from trainer.run.checkpoint import RunInfo, certificate, metadata, write_checkpoint
from trainer.run.oracle import Oracle, VerifierAnswer
from trainer.run.outcome import EpisodeCheck
from trainer.run.state import Counters, TrainState
from verifier.model.certificate import Certificate
from verifier.model.certificate_io import certificate_to_json

log = logging.getLogger(__name__)

class NetworkForm:
    """V and pi trained by Algorithm 1 on a growing box (module doc); ``oracle`` None: ``--no-verify``
    (the sampled check drives the curriculum, nothing is claimed).  ``start``: apply ``cfg.nets.init``."""

    KEYS = TrainState.KEYS

    def __init__(self, cfg: TrainConfig, oracle: Oracle | None, out_dir: Path, info: RunInfo, start: bool):
        self.cfg, self.oracle, self.out_dir, self.info = cfg, oracle, out_dir, info
        self.state = TrainState.fresh(cfg)
        self.networks = models.build(cfg, start=start)
        self.learner = Learner(cfg, self.networks, self.state.rng, extra_terms(cfg, self.state.rng))
        self._box: tuple[np.ndarray, np.ndarray] = cfg.box(self.state.curriculum.scale)
        self._scale = self.state.curriculum.scale

    @property
    def V(self) -> LyapunovNet:
        return self.networks.V

    @property
    def pi(self) -> ControllerNet:
        return self.networks.pi

    # -- what the loop reads -------------------------------------------------------------------------
    @property
    def finished(self) -> bool:
        return self.state.curriculum.certified_scale >= 1.0

    @property
    def certified_scale(self) -> float:
        return self.state.curriculum.certified_scale

    @property
    def episode_certified(self) -> int | None:
        return self.state.episode_certified

    @property
    def dataset_size(self) -> int:
        return len(self.state.D)

    def state_dict(self, counters: Counters) -> dict[str, Any]:
        return self.state.to_dict(self.cfg, counters, self.networks, self.learner.opt)

    def load_state_dict(self, data: dict[str, Any]) -> Counters:
        if "form" in data:
            raise ValueError(f"the state is of the {data['form']} form, not of the network one")
        return self.state.load(data, self.networks, self.learner.opt)

    # -- certificates --------------------------------------------------------------------------------
    def certificate(self, lo: np.ndarray, hi: np.ndarray, meta: dict | None = None) -> Certificate:
        """The current networks' claim on ``[lo, hi]``."""
        return certificate(self.cfg, self.networks, lo, hi, meta)

    def _metadata(self, answer: VerifierAnswer | None, verified: bool, scale: float, episode: int,
                  wall_s: float) -> dict:
        return metadata(self.cfg, self.info, answer, verified, episode, scale, wall_s)

    # -- an episode ----------------------------------------------------------------------------------
    def _start_state(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, str]:
        st = self.state
        while st.pending:
            x = np.clip(st.pending.pop(0), lo, hi)
            if np.abs(x).sum() > self.cfg.stop_norm:
                return x, "counterexample"
        return self.learner.box_points(lo, hi, 2)[st.rng.integers(0, 2)], "random"

    def train(self, episode: Episode) -> Training:
        """The start state, then the inner loop on the current box."""
        self._scale = self.state.curriculum.scale
        self._box = lo, hi = self.cfg.box(self._scale)
        x0, source = self._start_state(lo, hi)
        stats = self.learner.inner_loop(x0, lo, hi, self.state.D)
        return Training(self._scale, source, stats.steps, stats.loss_v, stats.loss_pi)

    def check(self, episode: Episode) -> EpisodeCheck:
        """The sampled pre-check, then (if it found nothing, or ``precheck`` is off) the verifier.  Without
        a verifier a passed sampled check grows the box (nothing is claimed)."""
        cfg, (lo, hi) = self.cfg, self._box
        cert = self.certificate(lo, hi)
        sampled = sampled_check(cert, cfg.sampled_checks, seed=cfg.seed * SAMPLE_SEED + episode.number)
        robust = cfg.leader_accel_max > 0  # the sublevel claim: the box-wide sampled decrease is no refutation
        if cfg.precheck and sampled.violated and not robust:
            return EpisodeCheck.sampled(sampled)
        if episode.ask is None:
            if not sampled.violated:
                self.state.curriculum.advance()
            return EpisodeCheck.skipped(sampled)
        check = EpisodeCheck.from_answer(episode.ask(cert))
        if robust and check.answer is not None:  # the history's note and the progress line name them
            check = replace(check, note=(check.note + " " + robust_note(check.answer.report)).strip())
        return check

    def certify(self, episode: Episode, check: EpisodeCheck) -> Certified:
        """Record the certificate on the current box (checkpoint, rollback anchor, curriculum); with
        ``jump_to_target``, try the same networks on the target box."""
        st, (lo, hi), scale = self.state, self._box, self._scale
        st.episode_certified = episode.number
        meta = self._metadata(check.answer, True, scale, episode.number, episode.wall_s())
        text = certificate_to_json(self.certificate(lo, hi, meta))
        st.best_cert_json = text
        st.snapshot(self.networks)
        write_checkpoint(self.out_dir, text, verified=True)
        log.info("episode %d: certified on box scale %.3f", episode.number, scale)
        note, jump_s = check.note, 0.0
        converged = st.curriculum.certified()
        if not converged and self.cfg.jump_to_target:
            converged, jump_s = self._jump_to_target(episode)
            if converged:
                note = (note + " the same networks verified on the target box").strip()
        return Certified(converged, note + (" converged" if converged else ""), jump_s)

    def _jump_to_target(self, episode: Episode) -> tuple[bool, float]:
        """Verify the networks just certified on a smaller box on the target box too (one more call).

        For a bias-free V and controller with the clamp inactive, the conditions are positively homogeneous,
        so a certificate on ``s * box`` often carries over; the verifier decides.  Returns (verified, s)."""
        assert self.oracle is not None
        lo, hi = self.cfg.box(1.0)
        check = EpisodeCheck.from_answer(self.oracle.verify(self.certificate(lo, hi)))
        if not check.verified:
            log.info("episode %d: the networks did not verify on the target box too", episode.number)
            return False, check.verifier_s
        meta = self._metadata(check.answer, True, 1.0, episode.number, episode.wall_s())
        text = certificate_to_json(self.certificate(lo, hi, meta))
        self.state.best_cert_json = text
        write_checkpoint(self.out_dir, text, verified=True)
        self.state.curriculum.scale = 1.0
        self.state.curriculum.certified()
        log.info("episode %d: the same networks verified on the target box", episode.number)
        return True, check.verifier_s

    def learn(self, check: EpisodeCheck) -> str:
        """Each counterexample and its neighbourhood into D (and the pending start states), then
        ``train(D)``."""
        st, cfg, (lo, hi) = self.state, self.cfg, self._box
        cexs = check.counterexamples
        for cex in cexs:
            st.D.add_neighbourhood(st.rng, cex, lo, hi, cfg.neighbourhood, cfg.neighbourhood_radius)
            st.pending.append(cex)
        robust = [] if check.answer is None or check.answer.report is None \
            else robust_counterexamples(check.answer.report)
        term = next((t for t in self.learner.extra_terms if isinstance(t, RobustTerm)), None)
        for x, d in robust if term is not None else []:  # (x, a_0): the term trains x at the a_0 that broke it
            term.add(x, d)
            st.pending.append(x)
        cexs = cexs + [x for x, _ in robust]
        if cexs:
            self.learner.train_on_D(lo, hi, st.D)
        return ""

    def rollback(self) -> int | None:
        """Back to the latest verified networks (``Learner.rollback``), no pending counterexamples."""
        st = self.state
        if st.anchor is None:
            return None
        self.learner.rollback(st.anchor)
        st.pending.clear()
        return st.episode_certified

    def write_final(self, counters: Counters, paused: bool) -> Path:
        """checkpoint.json: the latest certified networks if any, else the final ones marked unverified
        (a paused run's too)."""
        st = self.state
        if st.best_cert_json is not None:
            return write_checkpoint(self.out_dir, st.best_cert_json, verified=True)
        scale = st.curriculum.scale
        lo, hi = self.cfg.box(scale)
        meta = self._metadata(None, False, scale, counters.episode, counters.elapsed_s)
        return write_checkpoint(self.out_dir, self.certificate(lo, hi, meta), verified=False)
