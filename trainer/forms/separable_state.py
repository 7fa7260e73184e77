"""The separable form's state between episodes and its ``DIR/state.pt`` layout (``--lyapunov-form
separable``).

The same file name and atomic write as the network form's (``trainer.run.state``, so ``--overwrite`` and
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

The layout has no failure or outage counters (``state.Counters``): a resumed separable run starts them
at 0, so an episode without a verifier answer counts towards ``--episodes`` once the run is resumed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from trainer.config import TrainConfig
from trainer.run.state import STATE_FILE, Counters, state_form

FORM = "separable"
"""``state.pt``'s ``form`` for this layout; the network form's layout has no ``form`` key."""

KEYS = ("config", "W", "pi", "opt", "episode", "elapsed_s", "D", "np_rng", "torch_rng", "done", "final_verified",
        "checkpoint")
"""The keys a separable state must hold (besides ``form``)."""


@dataclass
class SeparableState:
    """What changes between episodes besides the networks, the optimiser and ``Counters`` (module doc):
    the run's numpy RNG, D, ``done``, ``final_verified``, ``checkpoint`` and ``last_parts``."""

    rng: np.random.Generator
    D: list[np.ndarray] = field(default_factory=list)
    done: bool = False
    final_verified: bool = False
    checkpoint: Path | None = None
    last_parts: dict[str, str] = field(default_factory=dict)

    def to_dict(self, cfg: TrainConfig, counters: Counters, V: nn.Module, pi: nn.Module,
                opt: torch.optim.Optimizer) -> dict[str, Any]:
        """The ``state.pt`` layout (module doc)."""
        return {
            "form": FORM, "config": cfg.as_dict(), "W": V.state_dict(), "pi": pi.state_dict(),
            "opt": opt.state_dict(), "episode": counters.episode, "elapsed_s": counters.elapsed_s,
            "D": [p.tolist() for p in self.D], "np_rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(), "done": self.done, "final_verified": self.final_verified,
            "checkpoint": None if self.checkpoint is None else self.checkpoint.name, "last_parts": self.last_parts,
        }

    def load(self, data: dict[str, Any], out_dir: Path, V: nn.Module, pi: nn.Module,
             opt: torch.optim.Optimizer) -> Counters:
        """Inverse of ``to_dict`` (networks, optimiser, D, both RNGs, bookkeeping); the counters.  ValueError
        (one line, naming the file) for another form's state or networks that do not fit the
        configuration."""
        path = out_dir / STATE_FILE
        if state_form(data) != FORM:
            raise ValueError(
                f"{path} is the state of a {state_form(data)} run, not of --lyapunov-form separable: "
                "resume it without --lyapunov-form, or start a new run with --overwrite"
            )
        try:
            V.load_state_dict(data["W"])
            pi.load_state_dict(data["pi"])
            opt.load_state_dict(data["opt"])
            self.rng.bit_generator.state = data["np_rng"]
            torch.set_rng_state(data["torch_rng"])
        except (RuntimeError, ValueError, TypeError, KeyError) as exc:
            reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise ValueError(f"{path}: the saved networks do not fit its configuration ({reason})") from None
        self.D = [np.asarray(p, dtype=np.float64) for p in data["D"]]
        self.done, self.final_verified = bool(data["done"]), bool(data["final_verified"])
        self.checkpoint = None if data["checkpoint"] is None else out_dir / data["checkpoint"]
        self.last_parts = dict(data.get("last_parts", {}))
        return Counters(int(data["episode"]), float(data["elapsed_s"]))
