"""Resumable training state: ``DIR/state.pt`` (networks, optimiser, D, curriculum, RNG, episode).

Written atomically (temporary file, then ``os.replace``) after every episode, so an interrupted run
loses at most the episode in progress.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

STATE_FILE = "state.pt"


def save_state(out_dir: Path, state: dict[str, Any]) -> Path:
    import torch

    path = out_dir / STATE_FILE
    tmp = path.with_suffix(".pt.tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)
    return path


def load_state(out_dir: Path) -> dict[str, Any]:
    import torch

    path = out_dir / STATE_FILE
    if not path.exists():
        raise FileNotFoundError(f"no resumable state at {path}")
    return torch.load(path, weights_only=False)
