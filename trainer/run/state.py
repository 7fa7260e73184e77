"""A run's resumable file ``DIR/state.pt``: the loop's ``Counters``, the network form's ``TrainState``,
and reading the file back (``load_state``, ``saved_config``).

``state.pt`` holds the configuration, the networks, the optimiser, the form's own state (D, the
curriculum, the RNG states, ...) and the loop's counters.  Each form of V has its layout: the network
form's is ``TrainState.to_dict`` (no ``form`` key), the separable form's is ``trainer.forms.separable_state``
(``"form": "separable"``).  It is written atomically (temporary file, then ``os.replace``) after every
episode, so an interrupted run loses at most the episode in progress.
"""

from __future__ import annotations

import copy
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from trainer.config import TrainConfig
from trainer.learning.curriculum import BoxCurriculum
from trainer.learning.dataset import ViolationSet
from trainer.model.models import Networks

STATE_FILE = "state.pt"


@dataclass
class Counters:
    """The loop's bookkeeping, the same for both forms.  ``episode``: episodes run; ``elapsed_s``: their
    wall seconds; ``failures``: consecutive episodes whose check failed since the last certificate (an
    unavailable verifier is no failure); ``unavailable``: episodes without a verifier answer, which do not
    count towards ``TrainConfig.episodes``."""

    episode: int = 0
    elapsed_s: float = 0.0
    failures: int = 0
    unavailable: int = 0

    @property
    def counted(self) -> int:
        """Episodes that count towards ``TrainConfig.episodes`` (those with a check of their own)."""
        return self.episode - self.unavailable


@dataclass
class TrainState:
    """The network form's state between episodes, besides the networks, the optimiser and ``Counters``.

    ``pending``: counterexamples (2N,) still to start an episode from; ``best_cert_json``: the latest
    verified certificate (None: none yet); ``anchor``: the networks of that certificate (the rollback
    target).
    """

    D: ViolationSet
    curriculum: BoxCurriculum
    rng: np.random.Generator
    pending: list[np.ndarray] = field(default_factory=list)
    episode_certified: int | None = None
    best_cert_json: str | None = None
    anchor: dict[str, Any] | None = None

    KEYS = ("config", "V", "pi", "opt", "D", "curriculum", "episode", "pending", "elapsed_s", "episode_certified",
            "best_cert_json", "np_rng", "torch_rng")
    """The keys a network-form state must hold (``anchor``, ``failures``, ``unavailable`` may be absent)."""

    @classmethod
    def fresh(cls, cfg: TrainConfig) -> TrainState:
        """The state before episode 1 (numpy's RNG seeded with ``cfg.seed``)."""
        return cls(
            D=ViolationSet(cfg.state_dim, cfg.dataset_max),
            curriculum=BoxCurriculum(cfg.initial_scale, cfg.growth),
            rng=np.random.default_rng(cfg.seed),
        )

    def snapshot(self, networks: Networks) -> None:
        """Keep a copy of ``networks`` as the rollback target."""
        self.anchor = {
            "V": copy.deepcopy(networks.V.state_dict()),
            "pi": copy.deepcopy(networks.pi.state_dict()),
        }

    def to_dict(
        self, cfg: TrainConfig, counters: Counters, networks: Networks, opt: torch.optim.Optimizer
    ) -> dict[str, Any]:
        """The ``state.pt`` layout of the network form."""
        return {
            "config": cfg.as_dict(),
            "V": networks.V.state_dict(),
            "pi": networks.pi.state_dict(),
            "opt": opt.state_dict(),
            "D": self.D.state(),
            "curriculum": (self.curriculum.scale, self.curriculum.certified_scale),
            "episode": counters.episode,
            "pending": [p.tolist() for p in self.pending],
            "elapsed_s": counters.elapsed_s,
            "episode_certified": self.episode_certified,
            "best_cert_json": self.best_cert_json,
            "anchor": self.anchor,
            "failures": counters.failures,
            "unavailable": counters.unavailable,
            "np_rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
        }

    def load(self, data: dict[str, Any], networks: Networks, opt: torch.optim.Optimizer) -> Counters:
        """Restore from ``to_dict``'s layout (the networks, the optimiser and torch's RNG too); the counters."""
        networks.V.load_state_dict(data["V"])
        networks.pi.load_state_dict(data["pi"])
        opt.load_state_dict(data["opt"])
        self.D.load(data["D"])
        self.curriculum.scale, self.curriculum.certified_scale = data["curriculum"]
        self.pending = [np.asarray(p) for p in data["pending"]]
        self.episode_certified = data["episode_certified"]
        self.best_cert_json = data["best_cert_json"]
        self.anchor = data.get("anchor")
        self.rng.bit_generator.state = data["np_rng"]
        torch.set_rng_state(data["torch_rng"])
        return Counters(data["episode"], data["elapsed_s"], data.get("failures", 0), data.get("unavailable", 0))


def save_state(out_dir: Path, state: dict[str, Any]) -> Path:
    """Write ``state`` to ``out_dir/state.pt`` atomically."""
    path = out_dir / STATE_FILE
    tmp = path.with_suffix(".pt.tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)
    return path


def load_state(out_dir: Path) -> dict[str, Any]:
    """Read ``out_dir/state.pt``: FileNotFoundError naming the path when there is none, ValueError (one
    line) when it is not a state file (truncated, corrupt, another file) or holds no configuration."""
    path = Path(out_dir) / STATE_FILE
    if not path.exists():
        raise FileNotFoundError(f"no resumable state at {path}")
    try:
        data = torch.load(path, weights_only=False)
    except Exception as exc:  # torch.load raises pickle, zip, EOF and runtime errors alike
        reason = (str(exc).splitlines() or [""])[0]
        raise ValueError(f"{path} is not a readable state file ({type(exc).__name__}: {reason})") from None
    if not isinstance(data, dict) or not isinstance(data.get("config"), dict):
        raise ValueError(f"{path} is not a training state (no saved configuration)")
    return data


def state_form(data: dict[str, Any]) -> str:
    """``separable`` or ``monolithic``: which layout the state ``data`` has (its ``form`` key)."""
    return str(data.get("form", "monolithic"))


def saved_config(data: dict[str, Any], path: Path) -> TrainConfig:
    """The configuration saved in the state ``data`` (read from ``path``); ValueError (one line) when it
    cannot be read, or when it names one form of V and the layout is the other's (a damaged file)."""
    try:
        saved = TrainConfig.from_dict(data["config"])
    except (TypeError, ValueError, KeyError) as exc:
        raise ValueError(f"{path}: its saved configuration cannot be read ({exc})") from None
    written_by = state_form(data)
    if (written_by == "separable") != (saved.nets.lyapunov_form == "separable"):
        raise ValueError(
            f"{path} is a {written_by} state but its configuration says --lyapunov-form "
            f"{saved.nets.lyapunov_form}: the file is damaged; start a new run with --overwrite"
        )
    return saved
