"""Progress during a solve: what the CLI's terminal line, the check's log lines and the service's jobs hear."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from verifier.kinds import Check


@dataclass(frozen=True)
class Progress:
    """A progress report during a solve.  ``best_bound``: an upper bound on the violation valid for the whole
    condition, non-increasing over a run; ``best_violation``: the largest float64-confirmed violation
    (> 0), or None while no counterexample is confirmed.  ``condition``: the one being solved, the sublevel
    claim's invariance included."""

    condition: Check
    elapsed_s: float
    best_bound: float | None
    best_violation: float | None
    nodes: int


ProgressCallback = Callable[[Progress], None]
