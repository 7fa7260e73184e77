"""The coupled polytope's fixed-point offsets kept on disk, so that a stopped design resumes (issue 30).

A design by ``trainer.robust_joint --closure S --resume FILE.npz`` writes, after every round of the fixed point
(``trainer.forms.joint_polytope.grow``'s ``on_offsets``), the offsets b (m,) the next round starts from, with a
digest of what they belong to: the loop and the closure settings (``joint_closure.loop_key``) and P's rows C
(m, 2N).  A rerun with the same digest starts from ``max(its own start, b)``, whatever its iteration's settings
(``--lam``, ``--far``, ``--newton``, ``--boost`` may change between runs); any b is only a starting point (the
design is judged by the exact check and the verifier, never by where it started).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np


class ResumeError(ValueError):
    """A resume file that is not one, or one written for another loop, closure or rows."""


def offsets_key(closure_key: str, rows: np.ndarray) -> str:
    """The digest a resume file must match: the closure's key and the rows (float64 bytes, shape)."""
    h = hashlib.sha256(closure_key.encode())
    C = np.ascontiguousarray(rows, dtype=np.float64)
    h.update(np.array(C.shape, dtype=np.int64).tobytes())
    h.update(C.tobytes())
    return h.hexdigest()


def save_offsets(path: Path, b: np.ndarray, key: str, rounds: int) -> None:
    """b and the number of rounds behind it at ``path``, written whole or not at all (a stop mid-write keeps the
    last complete file)."""
    tmp = path.with_name(path.name + ".part")
    with tmp.open("wb") as f:
        np.savez(f, b=np.asarray(b, dtype=np.float64), rounds=rounds, key=np.array(key))
    tmp.replace(path)


def load_offsets(path: Path, key: str, count: int) -> tuple[np.ndarray, int] | None:
    """The offsets (count,) kept at ``path`` and the rounds behind them, or None where there is no file; raises
    ``ResumeError`` where the file is not a resume file or was written for another design (``key``)."""
    if not path.exists():
        return None
    try:
        with np.load(path) as z:
            kept, b, rounds = str(z["key"]), np.asarray(z["b"], dtype=np.float64), int(z["rounds"])
    except (OSError, ValueError, KeyError) as exc:
        raise ResumeError(f"{path} is not a resume file: {exc}") from exc
    if kept != key:
        raise ResumeError(f"{path} holds the offsets of another design (loop, closure or rows): remove it or give "
                          "another --resume")
    if b.shape != (count,) or not np.all(np.isfinite(b)) or np.any(b <= 0.0):
        raise ResumeError(f"{path} holds {b.shape} offsets, not {count} finite positive ones")
    return b, rounds
