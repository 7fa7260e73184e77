"""Algorithm 1 of the paper: guided learning of a controller and a Lyapunov network, with the verifier
as the oracle of counterexamples and a box curriculum.  ``Trainer`` orchestrates; each job has its home:
``models.build`` (the networks), ``state.TrainState`` (what changes between episodes, resume),
``learner.Learner`` (losses, the inner loop, ``train(D)``, rollback), ``outcome`` (per-condition outcomes
and the verdict rule), ``checkpoint`` (export, metadata, atomic writes), ``history`` (rows and figure).

Per episode (the outer loop):

1. the initial state is the verifier's latest worst-case counterexample (positivity and decrease take
   turns) or, when there is none, a random point of the current box;
2. inner loop: simulate the closed loop from it with pi; at each step take one optimiser step on the
   loss assembly (L_V on the current state, a minibatch of D and random box points; L_pi; L_clamp) and
   add the state to D if it violates a condition at the trained margins;
3. export the certificate of the current box; a sampled float64 check first (a real violation found
   there saves the MILP call), then the verifier on both conditions;
4. verified: save the certificate and grow the box (stop at the target); otherwise put the
   counterexamples and their neighbourhoods in D and train on D plus random box points for some epochs.

State is saved after every episode (``state.pt``), rows go to ``history.csv``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from trainer import models
from trainer.checkpoint import RunInfo, certificate, metadata, prepare_run_dir, write_checkpoint
from trainer.config import TrainConfig
from trainer.history import EpisodeRecord, append_row, draw_figure, truncate
from trainer.learner import Learner, extra_terms
from trainer.models import ControllerNet, LyapunovNet
from trainer.oracle import Oracle, VerifierAnswer, await_verifier
from trainer.outcome import EpisodeCheck
from trainer.sampling import SampledCheck, sampled_check
from trainer.state import TrainState, load_state, save_state
from verifier.certificate import Certificate
from verifier.certificate_io import certificate_to_json

log = logging.getLogger(__name__)

ProgressFn = Callable[[EpisodeRecord], None]



@dataclass(frozen=True)
class TrainResult:
    """``certified_scale``: the largest certified box scale (0: none); ``checkpoint``: the file written
    (DIR/checkpoint.json, or DIR/checkpoint.unverified.json next to a verified one); ``stopped``: why the
    run paused before its episodes ran out ("" if it did not)."""

    certified: bool
    certified_scale: float
    episodes: int
    episode_certified: int | None
    wall_s: float
    checkpoint: Path | None
    stopped: str = ""
    interrupted: bool = False  # Ctrl-C: ``episodes`` is the last saved one; the figure is drawn


class Trainer:
    """One training run in ``out_dir`` (see the module doc); ``oracle=None`` trains without verifying.
    ``start=False`` skips the networks' initial weights (``resume`` loads them from the state);
    ``overwrite``: a fresh run may replace another run's files in ``out_dir`` (else a non-empty directory
    is refused); ``sleep``: how the trainer waits for an unavailable verifier (tests pass a fake)."""

    def __init__(
        self,
        config: TrainConfig,
        oracle: Oracle | None,
        out_dir: Path,
        command: str = "",
        progress: ProgressFn | None = None,
        start: bool = True,
        overwrite: bool = False,
        sleep: Callable[[float], None] = time.sleep,
    ):
        self.cfg = config
        self.overwrite = overwrite
        self._sleep = sleep
        self.stopped = ""
        self.oracle = oracle
        self.out_dir = Path(out_dir)
        self.progress = progress
        self.info = RunInfo(command, None if oracle is None else oracle.name, getattr(oracle, "mode", None))
        torch.manual_seed(config.seed)
        self.state = TrainState.fresh(config)
        self.networks = models.build(config, start=start)
        self.learner = Learner(config, self.networks, self.state.rng, extra_terms(config, self.state.rng))

    @property
    def V(self) -> LyapunovNet:
        return self.networks.V

    @property
    def pi(self) -> ControllerNet:
        return self.networks.pi

    @property
    def episode(self) -> int:
        return self.state.episode

    @classmethod
    def resume(
        cls,
        out_dir: Path,
        oracle: Oracle | None,
        command: str = "",
        progress: ProgressFn | None = None,
        episodes: int | None = None,
        config: TrainConfig | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ) -> Trainer:
        """Rebuild a run from ``out_dir/state.pt``: its own config (or ``config``, e.g. with other verifier
        settings), ``episodes`` replaced if given; history rows past the saved episode are dropped."""
        saved = load_state(Path(out_dir))
        if config is None:
            config = TrainConfig.from_dict(saved["config"])
        if episodes is not None:
            config = replace(config, episodes=episodes)
        trainer = cls(config, oracle, out_dir, command, progress, start=False, sleep=sleep)
        trainer.state.load(saved, trainer.networks, trainer.learner.opt)
        truncate(trainer.out_dir / "history.csv", trainer.episode)
        log.info("resumed %s at episode %d, box scale %.3f", out_dir, trainer.episode, trainer.state.curriculum.scale)
        return trainer

    # -- pieces of an episode -----------------------------------------------------------------------
    def certificate(self, lo: np.ndarray, hi: np.ndarray, meta: dict | None = None) -> Certificate:
        """The current networks' claim on ``[lo, hi]``."""
        return certificate(self.cfg, self.networks, lo, hi, meta)

    def _metadata(self, answer: VerifierAnswer | None, verified: bool, scale: float) -> dict:
        st = self.state
        return metadata(self.cfg, self.info, answer, verified, st.episode, scale, st.elapsed_s)

    def _start_state(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, str]:
        st = self.state
        while st.pending:
            x = np.clip(st.pending.pop(0), lo, hi)
            if np.abs(x).sum() > self.cfg.stop_norm:
                return x, "counterexample"
        return self.learner.box_points(lo, hi, 2)[st.rng.integers(0, 2)], "random"

    def _check(self, lo: np.ndarray, hi: np.ndarray) -> tuple[EpisodeCheck, SampledCheck]:
        """The sampled pre-check, then (if it found nothing, or ``precheck`` is off) the verifier."""
        cfg = self.cfg
        cert = self.certificate(lo, hi)
        sampled = sampled_check(cert, cfg.sampled_checks, seed=cfg.seed * 100003 + self.episode)
        if cfg.precheck and sampled.violated:
            return EpisodeCheck.sampled(sampled), sampled
        if self.oracle is None:
            return EpisodeCheck.skipped(sampled), sampled
        answer = self.oracle.verify(cert)
        if answer.report is None and answer.transient:
            answer = self._await_verifier(cert, answer)
        return EpisodeCheck.from_answer(answer), sampled

    def _await_verifier(self, cert: Certificate, answer: VerifierAnswer) -> VerifierAnswer:
        """``trainer.oracle.await_verifier`` for up to ``oracle.outage_wait_s``."""
        assert self.oracle is not None
        return await_verifier(self.oracle, cert, answer, self.cfg.oracle.outage_wait_s, self._sleep, self.episode)

    def _certified(self, check: EpisodeCheck, lo: np.ndarray, hi: np.ndarray, scale: float) -> None:
        """Record a certificate on the current box: checkpoint, rollback anchor, curriculum."""
        st = self.state
        st.episode_certified = st.episode
        text = certificate_to_json(self.certificate(lo, hi, self._metadata(check.answer, True, scale)))
        st.best_cert_json = text
        st.snapshot(self.networks)
        st.failures = 0
        write_checkpoint(self.out_dir, text, verified=True)
        log.info("episode %d: certified on box scale %.3f", st.episode, scale)

    # -- the outer loop -----------------------------------------------------------------------------
    def run_episode(self) -> EpisodeRecord:
        cfg, st = self.cfg, self.state
        t0 = time.monotonic()
        st.episode += 1
        scale = st.curriculum.scale
        lo, hi = cfg.box(scale)
        x0, source = self._start_state(lo, hi)
        stats = self.learner.inner_loop(x0, lo, hi, st.D)
        check, sampled = self._check(lo, hi)
        verifier_s = check.verifier_s
        note = check.note
        converged = False
        if check.verified:
            st.elapsed_s += time.monotonic() - t0
            self._certified(check, lo, hi, scale)
            converged = st.curriculum.certified()
            t0 = time.monotonic()
            if not converged and cfg.jump_to_target:
                jumped, jump_s = self._jump_to_target()
                verifier_s += jump_s
                if jumped:
                    converged = True
                    note = (note + " the same networks verified on the target box").strip()
        elif self.oracle is None and not sampled.violated:
            st.curriculum.advance()  # --no-verify: the sampled check drives the curriculum, nothing is claimed
        t_train = time.monotonic()
        if check.unavailable:  # an outage is no failed verification: no count, no rollback, nothing learnt
            st.unavailable += 1
            self.stopped = (
                f"the verifier gave no answer in episode {st.episode} ({check.note}); the run is paused with its "
                "state saved: continue it with --resume (and --verifier-url URL if the service is elsewhere)"
            )
            note = (note + " (verifier unavailable: not counted, run paused)").strip()
            log.error("%s", self.stopped)
        elif not check.verified:
            st.failures += 1
            cexs = check.counterexamples
            if cfg.rollback_after and st.anchor is not None and st.failures >= cfg.rollback_after:
                self._rollback()
                note = (note + f" rolled back to the networks of episode {st.episode_certified}").strip()
                cexs = []
            for cex in cexs:
                st.D.add_neighbourhood(st.rng, cex, lo, hi, cfg.neighbourhood, cfg.neighbourhood_radius)
                st.pending.append(cex)
            if cexs:
                self.learner.train_on_D(lo, hi, st.D)
        train_s = time.monotonic() - t_train
        st.elapsed_s += time.monotonic() - t0
        return EpisodeRecord(
            episode=st.episode,
            box_scale=scale,
            start=source,
            steps=stats.steps,
            loss_v=stats.loss_v,
            loss_pi=stats.loss_pi,
            dataset=len(st.D),
            pos_status=str(check.positivity.status),
            pos_violation=check.positivity.violation,
            pos_bound=check.positivity.bound,
            dec_status=str(check.decrease.status),
            dec_violation=check.decrease.violation,
            dec_bound=check.decrease.bound,
            verified=check.verified,
            verifier_s=round(verifier_s, 3),
            train_s=round(train_s, 3),
            wall_s=round(st.elapsed_s, 3),
            note=note + (" converged" if converged else ""),
        )

    def _jump_to_target(self) -> tuple[bool, float]:
        """Verify the networks just certified on a smaller box on the target box too (one more call).

        For a bias-free V and controller with the clamp inactive, the conditions are positively homogeneous,
        so a certificate on ``s * box`` often carries over; the verifier decides.  Returns (verified, s)."""
        assert self.oracle is not None
        lo, hi = self.cfg.box(1.0)
        check = EpisodeCheck.from_answer(self.oracle.verify(self.certificate(lo, hi)))
        if not check.verified:
            log.info("episode %d: the networks did not verify on the target box too", self.episode)
            return False, check.verifier_s
        text = certificate_to_json(self.certificate(lo, hi, self._metadata(check.answer, True, 1.0)))
        self.state.best_cert_json = text
        write_checkpoint(self.out_dir, text, verified=True)
        self.state.curriculum.scale = 1.0
        self.state.curriculum.certified()
        log.info("episode %d: the same networks verified on the target box", self.episode)
        return True, check.verifier_s

    def _rollback(self) -> None:
        """Back to the latest verified networks (``Learner.rollback``), no pending counterexamples."""
        st = self.state
        assert st.anchor is not None
        self.learner.rollback(st.anchor)
        st.pending.clear()
        st.failures = 0
        log.info("episode %d: rolled back to the networks verified in episode %s", st.episode, st.episode_certified)

    def _write_final(self) -> Path:
        """checkpoint.json: the latest certified networks if any, else the final ones marked unverified."""
        st = self.state
        if st.best_cert_json is not None:
            return write_checkpoint(self.out_dir, st.best_cert_json, verified=True)
        lo, hi = self.cfg.box(st.curriculum.scale)
        meta = self._metadata(None, False, st.curriculum.scale)
        return write_checkpoint(self.out_dir, self.certificate(lo, hi, meta), verified=False)

    def run(self) -> TrainResult:
        """Episodes until the target box is certified or ``episodes`` have run."""
        st = self.state
        if st.episode == 0:
            prepare_run_dir(self.out_dir, self.overwrite)
        history = self.out_dir / "history.csv"
        converged = st.curriculum.certified_scale >= 1.0
        self.stopped = ""
        saved = st.episode
        try:
            while not converged and not self.stopped and st.counted < self.cfg.episodes:
                record = self.run_episode()
                converged = record.verified and st.curriculum.certified_scale >= 1.0
                append_row(history, record)
                save_state(self.out_dir, st.to_dict(self.cfg, self.networks, self.learner.opt))
                saved = st.episode
                if self.progress is not None:
                    self.progress(record)
        except KeyboardInterrupt:  # the state on disk is the last finished episode's; --resume goes on from it
            log.info("interrupted in episode %d; the state of episode %d is kept", st.episode, saved)
            draw_figure(history, self.out_dir)
            checkpoint = self.out_dir / "checkpoint.json"
            return TrainResult(certified=False, certified_scale=0.0, episodes=saved, episode_certified=None,
                               wall_s=st.elapsed_s, checkpoint=checkpoint if checkpoint.exists() else None,
                               interrupted=True)
        checkpoint = self._write_final()
        draw_figure(history, self.out_dir)
        return TrainResult(
            certified=st.best_cert_json is not None and self.oracle is not None,
            certified_scale=st.curriculum.certified_scale if self.oracle is not None else 0.0,
            episodes=st.episode,
            episode_certified=st.episode_certified,
            wall_s=st.elapsed_s,
            checkpoint=checkpoint,
            stopped=self.stopped,
        )
