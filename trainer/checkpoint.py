"""The run's certificate file ``DIR/checkpoint.json``: export of the networks with their metadata, written
atomically (temporary file, then ``os.replace``), so a reader never sees half a file.

``metadata.verified`` is true only for networks the verifier verified on that box (``EpisodeCheck.verified``);
``metadata.trainer`` holds the command, the full configuration (without the token), the episode and the
wall time, ``metadata.verifier`` the verifier's per-condition answers.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trainer.config import TrainConfig
from trainer.export import to_certificate
from trainer.models import Networks
from trainer.oracle import VerifierAnswer
from verifier.certificate import Certificate, certificate_to_json

CHECKPOINT_FILE = "checkpoint.json"


def write_text_atomic(path: Path, text: str) -> Path:
    """Write ``text`` (plus a final newline) to ``path`` through a temporary file in the same folder."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path


@dataclass(frozen=True)
class RunInfo:
    """What the metadata says about the run: its command and how the verifier was reached."""

    command: str = ""
    oracle: str | None = None
    oracle_mode: str | None = None


def metadata(
    cfg: TrainConfig,
    info: RunInfo,
    answer: VerifierAnswer | None,
    verified: bool,
    episode: int,
    scale: float,
    wall_s: float,
) -> dict[str, Any]:
    """``metadata`` of an exported certificate (``verified`` as decided by the caller's verdict rule)."""
    meta: dict[str, Any] = {
        "trainer": {
            "command": info.command,
            "episode": episode,
            "episodes_run": episode,
            "box_scale": scale,
            "wall_s": round(wall_s, 2),
            "config": cfg.as_dict(),
            "oracle": info.oracle,
            "oracle_mode": info.oracle_mode,
        },
        "verified": bool(verified),
    }
    if answer is not None and answer.report is not None:
        meta["verifier"] = {
            name: {
                "status": r.status.value,
                "max_violation": r.max_violation,
                "upper_bound": r.upper_bound,
                "solve_time_s": r.solve_time_s,
                "mode": r.mode,
            }
            for name, r in answer.report.conditions.items()
        }
    return meta


def certificate(
    cfg: TrainConfig, networks: Networks, lo: np.ndarray, hi: np.ndarray, meta: dict[str, Any] | None = None
) -> Certificate:
    """The claim of ``networks`` on the box ``[lo, hi]`` (2N,) with ``cfg``'s margins."""
    return to_certificate(networks.V, networks.pi, cfg.vehicles, cfg.dt, lo, hi, cfg.eps1, cfg.eps2, meta)


def write_checkpoint(out_dir: Path, cert: Certificate | str) -> Path:
    """Write ``out_dir/checkpoint.json`` atomically (a certificate, or its JSON text)."""
    text = cert if isinstance(cert, str) else certificate_to_json(cert)
    return write_text_atomic(out_dir / CHECKPOINT_FILE, text)
