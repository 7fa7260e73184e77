"""The training loop, one for both forms of V: ``Trainer`` runs the episodes of a run in ``DIR``; what
differs between the network form (``trainer.forms.network_form``, the paper's Algorithm 1) and the separable
form (``trainer.forms.separable_form``, issue 13) is the ``Form``: what is learned, the loss, the check and
its oracle strategy, the certificate written.

The loop owns what both forms share:

* the run directory (a fresh run refuses a non-empty one unless ``overwrite``) and ``--resume``
  (``Trainer.resume``: the saved configuration, the form's state, history rows past the saved episode
  dropped);
* the episode budget (``TrainConfig.episodes``; an episode without a verifier answer does not count,
  as far as the form's ``state.pt`` keeps that count across a resume: the separable layout does not)
  and the stop once the form's goal is reached;
* the verifier's outages: an unavailable verifier is asked again with back-off for up to
  ``--outage-wait-s``; if it still gives no answer the episode is no failed check, nothing is learnt
  and the run pauses (``TrainResult.stopped``; exit 4; ``--resume`` continues);
* rollback: after ``rollback_after`` consecutive failed checks the form goes back to its latest
  verified networks (a form without any does nothing);
* per episode a ``history.csv`` row, ``state.pt`` and the progress callback; at the end the form's final
  write (``checkpoint.json``, or ``checkpoint.unverified.json`` beside a verified one) and
  ``verification.png``;
* Ctrl-C: the episode under way is dropped, the state on disk is the last finished episode's, the figure
  is drawn.

Each episode: ``Form.train``, ``Form.check`` (the oracle through ``Episode.ask``), then verified:
``Form.certify``; no answer: the pause; otherwise ``Form.learn`` from the counterexamples (or the
rollback).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Protocol, TypeVar

import torch

from trainer.config import TrainConfig
from trainer.forms.form_types import Certified, Episode, Training
from trainer.run.checkpoint import RunInfo, prepare_run_dir
from trainer.run.history import EpisodeRecord, append_row, draw_figure, truncate
from trainer.run.oracle import Oracle, VerifierAnswer, await_verifier
from trainer.run.outcome import ConditionOutcome
from trainer.run.state import STATE_FILE, Counters, load_state, save_state, saved_config
from verifier.model.certificate import Certificate

log = logging.getLogger(__name__)

ProgressFn = Callable[[EpisodeRecord], None]
HISTORY_FILE = "history.csv"


class Check(Protocol):
    """What an episode's check found (``outcome.EpisodeCheck``, ``separable_form.ProbeCheck``):
    positivity and decrease outcomes, the verdict, the verifier's answer (None: not asked), a note and
    the verifier's seconds."""

    @property
    def positivity(self) -> ConditionOutcome: ...
    @property
    def decrease(self) -> ConditionOutcome: ...
    @property
    def verified(self) -> bool: ...
    @property
    def unavailable(self) -> bool: ...
    @property
    def answer(self) -> VerifierAnswer | None: ...
    @property
    def note(self) -> str: ...
    @property
    def verifier_s(self) -> float: ...


C = TypeVar("C", bound=Check)


class Form(Protocol[C]):
    """The part of a run that depends on the form of V (see the module doc), with its own kind of check
    ``C``.  ``KEYS``: the keys its ``state.pt`` layout must hold."""

    KEYS: tuple[str, ...]

    def train(self, episode: Episode) -> Training:
        """The episode's optimisation before the check."""
        ...

    def check(self, episode: Episode) -> C:
        """The current networks' claim checked: sampled, and through ``episode.ask`` unless --no-verify."""
        ...

    def certify(self, episode: Episode, check: C) -> Certified:
        """A verified check: write the certificate, keep the networks, move on (or finish)."""
        ...

    def learn(self, check: C) -> str:
        """A failed check: learn from its counterexamples; a note for the history ("" if none)."""
        ...

    def rollback(self) -> int | None:
        """Back to the latest verified networks; the episode that verified them (None: there are none,
        nothing done)."""
        ...

    @property
    def finished(self) -> bool:
        """The run's goal is reached (a resumed finished run stops at once)."""
        ...

    @property
    def certified_scale(self) -> float:
        """The largest certified box scale (1.0: the target claim; 0: none)."""
        ...

    @property
    def episode_certified(self) -> int | None: ...

    @property
    def dataset_size(self) -> int:
        """Points in the counterexample set D."""
        ...

    def write_final(self, counters: Counters, paused: bool) -> Path | None:
        """The checkpoint after the last episode (``paused``: the run stops for an outage); the file."""
        ...

    def state_dict(self, counters: Counters) -> dict[str, Any]:
        """The ``state.pt`` layout of this form."""
        ...

    def load_state_dict(self, data: dict[str, Any]) -> Counters:
        """Restore from ``state_dict``'s layout (ValueError, one line, when it does not fit); the counters."""
        ...


def build_form(config: TrainConfig, oracle: Oracle | None, out_dir: Path, info: RunInfo, start: bool) -> Form[Any]:
    """The form of ``config.nets.lyapunov_form`` (torch's RNG seeded by the caller)."""
    if config.nets.lyapunov_form == "separable":
        from trainer.forms.separable_form import SeparableForm

        return SeparableForm(config, oracle, out_dir, info, start)
    from trainer.forms.network_form import NetworkForm

    return NetworkForm(config, oracle, out_dir, info, start)


@dataclass(frozen=True)
class TrainResult:
    """``certified``: a verified certificate was written (``certified_scale``: the largest certified box
    scale, 1.0 for the target claim; 0 without a verifier); ``checkpoint``: the file written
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
    """One training run in ``out_dir`` (see the module doc), of either form of V; ``oracle=None`` trains
    without verifying.  ``start=False`` skips the networks' initial weights (``resume`` loads them from
    the state); ``overwrite``: a fresh run may replace another run's files in ``out_dir`` (else a
    non-empty directory is refused; a verified ``checkpoint.json`` is only replaced by a verified one);
    ``progress``: called with each episode's ``EpisodeRecord``; ``sleep``: how the loop waits for an
    unavailable verifier (tests pass a fake)."""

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
        self.oracle = oracle
        self.out_dir = Path(out_dir)
        self.progress = progress
        self.overwrite = overwrite
        self._sleep = sleep
        self.stopped = ""
        self.counters = Counters()
        info = RunInfo(command, None if oracle is None else oracle.name, getattr(oracle, "mode", None))
        torch.manual_seed(config.seed)
        self.form = build_form(config, oracle, self.out_dir, info, start)

    @property
    def episode(self) -> int:
        return self.counters.episode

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
        settings), ``episodes`` replaced if given; history rows past the saved episode are dropped.
        FileNotFoundError / ValueError (one line) for a missing, unreadable, incomplete or damaged state."""
        out_dir = Path(out_dir)
        data = load_state(out_dir)
        config = saved_config(data, out_dir / STATE_FILE) if config is None else config
        if episodes is not None:
            config = replace(config, episodes=episodes)
        trainer = cls(config, oracle, out_dir, command, progress, start=False, sleep=sleep)
        missing = [key for key in trainer.form.KEYS if key not in data]
        if missing:
            raise ValueError(f"{out_dir / STATE_FILE} is not a complete {config.nets.lyapunov_form} state "
                             f"(missing: {', '.join(missing)})")
        trainer.counters = trainer.form.load_state_dict(data)
        truncate(out_dir / HISTORY_FILE, trainer.episode)
        log.info("resumed %s at episode %d (%d points in D)", out_dir, trainer.episode, trainer.form.dataset_size)
        return trainer

    def _ask(self, episode: int) -> Callable[[Certificate], VerifierAnswer] | None:
        """The oracle for the episode's check: an unavailable one is asked again for up to
        ``oracle.outage_wait_s`` (``trainer.run.oracle.await_verifier``)."""
        oracle = self.oracle
        if oracle is None:
            return None

        def ask(cert: Certificate) -> VerifierAnswer:
            answer = oracle.verify(cert)
            if answer.report is None and answer.transient:
                answer = await_verifier(oracle, cert, answer, self.cfg.oracle.outage_wait_s, self._sleep, episode)
            return answer

        return ask

    def run_episode(self) -> EpisodeRecord:
        """One episode (module doc); the counters advanced, the row returned (not yet written)."""
        cfg, counters, form = self.cfg, self.counters, self.form
        t0 = time.monotonic()
        counters.episode += 1
        episode = Episode(counters.episode, lambda: counters.elapsed_s + time.monotonic() - t0,
                          self._ask(counters.episode))
        training = form.train(episode)
        train_s = time.monotonic() - t0
        check = form.check(episode)
        note, verifier_s = check.note, check.verifier_s
        if check.verified:
            certified = form.certify(episode, check)
            counters.failures = 0
            note, verifier_s = certified.note, verifier_s + certified.verifier_s
        elif check.unavailable:  # an outage is no failed check: no count, no rollback, nothing learnt
            counters.unavailable += 1
            self.stopped = (
                f"the verifier gave no answer in episode {counters.episode} ({_error(check)}); the run is paused with "
                "its state saved: continue it with --resume (and --verifier-url URL if the service is elsewhere)"
            )
            note = _joined(note, "(verifier unavailable: not counted, run paused)")
            log.error("%s", self.stopped)
        else:
            counters.failures += 1
            t_learn = time.monotonic()
            verified_in = form.rollback() if cfg.rollback_after and counters.failures >= cfg.rollback_after else None
            if verified_in is not None:
                counters.failures = 0
                note = _joined(note, f"rolled back to the networks of episode {verified_in}")
                log.info("episode %d: rolled back to the networks verified in episode %s", counters.episode,
                         verified_in)
            else:
                note = _joined(note, form.learn(check))
            train_s += time.monotonic() - t_learn
        counters.elapsed_s += time.monotonic() - t0
        pos, dec = check.positivity, check.decrease
        return EpisodeRecord(
            episode=counters.episode, box_scale=training.box_scale, start=training.start, steps=training.steps,
            loss_v=training.loss_v, loss_pi=training.loss_pi, dataset=form.dataset_size,
            pos_status=str(pos.status), pos_violation=pos.violation, pos_bound=pos.bound,
            dec_status=str(dec.status), dec_violation=dec.violation, dec_bound=dec.bound,
            verified=check.verified, verifier_s=round(verifier_s, 3), train_s=round(train_s, 3),
            wall_s=round(counters.elapsed_s, 3), note=note,
        )

    def run(self) -> TrainResult:
        """Episodes until the form's goal is reached or ``episodes`` have run (a resumed run goes on from
        its saved episode; a finished one stops at once); then the form's final write and the figure."""
        counters, form = self.counters, self.form
        if counters.episode == 0:
            prepare_run_dir(self.out_dir, self.overwrite)
        history = self.out_dir / HISTORY_FILE
        self.stopped = ""
        saved = counters.episode
        try:
            while not form.finished and not self.stopped and counters.counted < self.cfg.episodes:
                record = self.run_episode()
                append_row(history, record)
                save_state(self.out_dir, form.state_dict(counters))
                saved = counters.episode
                if self.progress is not None:
                    self.progress(record)
        except KeyboardInterrupt:  # the state on disk is the last finished episode's; --resume goes on from it
            log.info("interrupted in episode %d; the state of episode %d is kept", counters.episode, saved)
            draw_figure(history, self.out_dir)
            checkpoint = self.out_dir / "checkpoint.json"
            return TrainResult(certified=False, certified_scale=0.0, episodes=saved, episode_certified=None,
                               wall_s=counters.elapsed_s, checkpoint=checkpoint if checkpoint.exists() else None,
                               interrupted=True)
        checkpoint = form.write_final(counters, paused=bool(self.stopped))
        draw_figure(history, self.out_dir)
        scale = form.certified_scale if self.oracle is not None else 0.0
        return TrainResult(
            certified=scale > 0,
            certified_scale=scale,
            episodes=counters.episode,
            episode_certified=form.episode_certified,
            wall_s=counters.elapsed_s,
            checkpoint=checkpoint,
            stopped=self.stopped,
        )


def _error(check: Check) -> str:
    """Why the verifier gave no answer (the first 200 characters)."""
    return "" if check.answer is None else check.answer.error[:200]


def _joined(note: str, more: str) -> str:
    """``note`` then ``more`` (a space between, the ends stripped); ``note`` itself when ``more`` is empty."""
    return (note + " " + more).strip() if more else note
