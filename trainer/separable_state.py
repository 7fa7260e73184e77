"""The separable form's resumable state: ``DIR/state.pt`` of a ``--lyapunov-form separable`` run.

The same file name and atomic write as the monolithic form's ``trainer.state`` (so ``--overwrite`` and
``--resume`` find it), with its own layout, marked ``"form": "separable"``:

* ``config``: the run's ``TrainConfig.as_dict()`` (the decays, the oracle settings and the seed included);
* ``W``: the ``SeparableV`` module's state (W, the supply h and the buffer c), ``pi``: the controller's,
  ``opt``: Adam's;
* ``episode``: episodes run; ``elapsed_s``: wall seconds of those episodes; ``D``: the pair
  counterexamples, rows ``(y (2,), z (2,))`` (``y = nan`` for vehicle 1);
* ``np_rng``, ``torch_rng``: both generators' states, so a resumed run draws what an uninterrupted one
  would have drawn;
* ``done``: the probe was proven and the N-vehicle certificate written (a resumed run stops at once);
  ``final_verified``: that certificate's ``metadata.verified``; ``checkpoint``: the file last written;
  ``last_parts``: the latest probe answer's part statuses (``{name: status}``, for the metadata).

It is written after every episode, so an interrupted run loses at most the episode in progress.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from trainer.state import STATE_FILE, load_state

FORM = "separable"
"""``state.pt``'s ``form`` for this layout; the monolithic layout has no ``form`` key."""

KEYS = ("config", "W", "pi", "opt", "episode", "elapsed_s", "D", "np_rng", "torch_rng", "done", "final_verified",
        "checkpoint")
"""The keys a separable state must hold (besides ``form``)."""


def state_form(data: dict[str, Any]) -> str:
    """``separable`` or ``monolithic``: which trainer wrote the state ``data``."""
    return str(data.get("form", "monolithic"))


def load_separable_state(out_dir: Path) -> dict[str, Any]:
    """Read and check ``out_dir/state.pt``: FileNotFoundError when there is none, ValueError (one line,
    naming the file) when it cannot be read, is a monolithic run's state or lacks a key."""
    data = load_state(out_dir)
    path = Path(out_dir) / STATE_FILE
    if state_form(data) != FORM:
        raise ValueError(
            f"{path} is the state of a {state_form(data)} run, not of --lyapunov-form separable: "
            "resume it without --lyapunov-form, or start a new run with --overwrite"
        )
    missing = [key for key in KEYS if key not in data]
    if missing:
        raise ValueError(f"{path} is not a complete separable state (missing: {', '.join(missing)})")
    return data
