"""The run's certificate file ``DIR/checkpoint.json``: export of the networks with their metadata, written
atomically (temporary file, then ``os.replace``), so a reader never sees half a file.

``metadata.verified`` is true only for networks the verifier verified on that box (``EpisodeCheck.verified``);
``metadata.trainer`` holds the command, the full configuration (without the token), the episode and the
wall time, ``metadata.verifier`` the verifier's per-condition answers.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trainer.config import TrainConfig
from trainer.model.export import to_certificate
from trainer.model.models import Networks
from trainer.run.oracle import VerifierAnswer
from verifier.model.certificate import Certificate
from verifier.model.certificate_io import certificate_to_json

CHECKPOINT_FILE = "checkpoint.json"
UNVERIFIED_FILE = "checkpoint.unverified.json"
RUN_FILES = ("history.csv", "state.pt", "state.pt.tmp", "verification.png", UNVERIFIED_FILE, CHECKPOINT_FILE + ".tmp")
"""What ``--overwrite`` removes (``checkpoint.json`` stays until replaced, see ``write_checkpoint``)."""

log = logging.getLogger(__name__)


class RunDirectoryError(ValueError):
    """The run directory holds another run (exit 2 from the CLI)."""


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
    """The claim of ``networks`` on the box ``[lo, hi]`` (n,) with ``cfg``'s margins (its platoon or plant);
    with ``cfg.leader_accel_max`` > 0 the robust sublevel claim
    (``trainer.learning.robust_claim.robust_certificate``)."""
    plant = None if cfg.plant is None else cfg.plant.model()
    cert = to_certificate(networks.V, networks.pi, cfg.vehicles, cfg.dt, lo, hi, cfg.eps1, cfg.eps2, meta, plant)
    if cfg.leader_accel_max > 0:  # the robust sublevel claim (issue 30)
        from trainer.learning.robust_claim import robust_certificate

        cert = robust_certificate(cert, cfg.leader_accel_max, cfg.robust_level_fraction)
    return cert


def holds_verified(path: Path) -> bool:
    """True when ``path`` is a certificate file whose ``metadata.verified`` is true."""
    try:
        meta = json.loads(path.read_text(encoding="utf-8")).get("metadata") or {}
    except (OSError, ValueError, AttributeError):
        return False
    return isinstance(meta, dict) and meta.get("verified") is True


def write_checkpoint(out_dir: Path, cert: Certificate | str, verified: bool) -> Path:
    """Write ``out_dir/checkpoint.json`` atomically (a certificate, or its JSON text); returns the path.

    A verified checkpoint is never replaced by an unverified one: that one goes to
    ``checkpoint.unverified.json`` instead (with a warning)."""
    text = cert if isinstance(cert, str) else certificate_to_json(cert)
    path = out_dir / CHECKPOINT_FILE
    if not verified and holds_verified(path):
        path = out_dir / UNVERIFIED_FILE
        log.warning("%s holds a verified certificate; the unverified one is written to %s", CHECKPOINT_FILE, path)
    return write_text_atomic(path, text)


def prepare_run_dir(out_dir: Path, overwrite: bool) -> None:
    """Make ``out_dir`` ready for a fresh run.  A non-empty directory is refused (``RunDirectoryError``)
    unless ``overwrite``; then the previous run's history, state and figure are removed, and its
    checkpoint is kept until this run writes one (a verified one is only ever replaced by a verified one)."""
    if out_dir.exists() and not out_dir.is_dir():
        raise RunDirectoryError(f"{out_dir} is a file, not a run directory")
    out_dir.mkdir(parents=True, exist_ok=True)
    entries = sorted(p.name for p in out_dir.iterdir())
    if not entries:
        return
    if not overwrite:
        what = ", ".join(entries[:5]) + (", ..." if len(entries) > 5 else "")
        verified = " (its checkpoint.json is verified)" if holds_verified(out_dir / CHECKPOINT_FILE) else ""
        raise RunDirectoryError(
            f"{out_dir} is not empty{verified}: {what}; pass --resume to continue that run or --overwrite to "
            "start a new one there"
        )
    for name in RUN_FILES:
        (out_dir / name).unlink(missing_ok=True)
    log.info("--overwrite: removed the previous run's files in %s", out_dir)
