"""A run's mutable state (``TrainState``) and its resumable file ``DIR/state.pt``.

``state.pt`` holds the configuration, the networks, the optimiser, D, the curriculum, the pending
counterexamples, the RNG states and the bookkeeping below.  It is written atomically (temporary file,
then ``os.replace``) after every episode, so an interrupted run loses at most the episode in progress.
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
from trainer.curriculum import BoxCurriculum
from trainer.dataset import ViolationSet
from trainer.models import Networks

STATE_FILE = "state.pt"


@dataclass
class TrainState:
    """Everything of a run that changes between episodes, except the networks and the optimiser.

    ``pending``: counterexamples (2N,) still to start an episode from; ``elapsed_s``: training wall
    seconds so far; ``best_cert_json``: the latest verified certificate (None: none yet); ``anchor``: the
    networks of that certificate (the rollback target); ``failures``: consecutive episodes whose
    verification failed since the last certificate (an unavailable verifier is no failure);
    ``unavailable``: episodes without a verifier answer, which do not count towards ``episodes``.
    """

    D: ViolationSet
    curriculum: BoxCurriculum
    rng: np.random.Generator
    episode: int = 0
    pending: list[np.ndarray] = field(default_factory=list)
    elapsed_s: float = 0.0
    episode_certified: int | None = None
    best_cert_json: str | None = None
    anchor: dict[str, Any] | None = None
    failures: int = 0
    unavailable: int = 0

    @property
    def counted(self) -> int:
        """Episodes that count towards ``TrainConfig.episodes`` (those with a check of their own)."""
        return self.episode - self.unavailable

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

    def to_dict(self, cfg: TrainConfig, networks: Networks, opt: torch.optim.Optimizer) -> dict[str, Any]:
        """The ``state.pt`` layout."""
        return {
            "config": cfg.as_dict(),
            "V": networks.V.state_dict(),
            "pi": networks.pi.state_dict(),
            "opt": opt.state_dict(),
            "D": self.D.state(),
            "curriculum": (self.curriculum.scale, self.curriculum.certified_scale),
            "episode": self.episode,
            "pending": [p.tolist() for p in self.pending],
            "elapsed_s": self.elapsed_s,
            "episode_certified": self.episode_certified,
            "best_cert_json": self.best_cert_json,
            "anchor": self.anchor,
            "failures": self.failures,
            "unavailable": self.unavailable,
            "np_rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
        }

    def load(self, data: dict[str, Any], networks: Networks, opt: torch.optim.Optimizer) -> None:
        """Restore from ``to_dict``'s layout (the networks, the optimiser and torch's RNG too); ValueError
        for a state of the separable form (``trainer.separable_state``)."""
        if "form" in data:
            raise ValueError(f"the state is of the {data['form']} form, not of the monolithic one")
        networks.V.load_state_dict(data["V"])
        networks.pi.load_state_dict(data["pi"])
        opt.load_state_dict(data["opt"])
        self.D.load(data["D"])
        self.curriculum.scale, self.curriculum.certified_scale = data["curriculum"]
        self.episode = data["episode"]
        self.pending = [np.asarray(p) for p in data["pending"]]
        self.elapsed_s = data["elapsed_s"]
        self.episode_certified = data["episode_certified"]
        self.best_cert_json = data["best_cert_json"]
        self.anchor = data.get("anchor")
        self.failures = data.get("failures", 0)
        self.unavailable = data.get("unavailable", 0)
        self.rng.bit_generator.state = data["np_rng"]
        torch.set_rng_state(data["torch_rng"])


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
