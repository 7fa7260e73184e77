"""One deadline for a whole request (``time.perf_counter`` seconds; None: no deadline)."""

from __future__ import annotations

import time


def deadline_left(deadline: float | None) -> float | None:
    """Seconds left to ``deadline`` (None: no deadline), at least 1 ms."""
    return None if deadline is None else max(deadline - time.perf_counter(), 1e-3)
