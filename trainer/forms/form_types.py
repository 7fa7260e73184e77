"""What the training loop (``trainer.run.loop``) and its two forms (``trainer.forms.network_form``,
``trainer.forms.separable_form``) hand each other: the episode under way, what its training did, what a form
did with a verified check.  Below all three, so that neither form imports the loop.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from trainer.run.oracle import VerifierAnswer
from verifier.model.certificate import Certificate


@dataclass(frozen=True)
class Episode:
    """What a form sees of the episode under way: its ``number``, ``wall_s()`` (the run's wall seconds so
    far, this episode's included) and ``ask`` (the oracle, waiting out an outage; None: ``--no-verify``)."""

    number: int
    wall_s: Callable[[], float]
    ask: Callable[[Certificate], VerifierAnswer] | None


@dataclass(frozen=True)
class Training:
    """What an episode's training did: the box scale trained on, the start (history's ``start``
    column), the optimiser steps and the mean L_V and L_pi over them."""

    box_scale: float
    start: str
    steps: int
    loss_v: float
    loss_pi: float


@dataclass(frozen=True)
class Certified:
    """What a form did with a verified check: ``finished`` (the run's goal is reached: stop), the
    episode's ``note`` and the ``verifier_s`` of any further verifier calls."""

    finished: bool
    note: str
    verifier_s: float = 0.0
