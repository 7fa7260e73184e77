"""Many objectives over one model of few binaries, every assignment of the binaries fixed in its LP.

``HighsSolver.solve_objectives`` takes this path where ``enumerates`` says so (``HighsSolver.solve_enumerated``
reads the answers); exact (the binaries are the model's only integer columns), and on small models several times
faster than HiGHS's branch and bound (its MIP start-up costs about 12 ms even on a 2-binary model; an LP re-solve
in place a fraction of that).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import highspy
import numpy as np

from verifier.encoding.milp import Milp

ENUMERATE_BINARIES = 6
"""``solve_objectives`` enumerates the binaries of a model with at most this many (2^6 = 64 LPs per objective)
instead of branching (was 4; robust_joint_n2's 144 facets of 5 binaries 4.9 s -> 1.7 s, the same bounds)."""
ENUMERATE_MORE, ENUMERATE_WORK = 8, 40_000
"""Up to 8 binaries are enumerated too where ``2^binaries * rows <= 40,000``: robust_softcore_n5's polygons (8, 120
rows) 0.44 s against 2.4 to 3.2 s branched (bounds within 4e-14); robust_joint_n5's (8, 377 rows) ~2.7x slower."""


def enumerates(milp: Milp) -> bool:
    """Whether ``HighsSolver.solve_objectives`` enumerates ``milp``'s binaries rather than branching."""
    b = milp.num_binaries
    return b > 0 and (b <= ENUMERATE_BINARIES or (b <= ENUMERATE_MORE and 2 ** b * milp.num_rows <= ENUMERATE_WORK))


@dataclass(frozen=True)
class Enumerated:
    """Per objective the best ``(value, point)`` over the feasible assignments (``(-inf, None)`` where none was
    optimal), why an objective failed (``""``: it did not; ``"time limit"`` or HiGHS's status), and how many
    assignments were feasible for the column bounds."""

    best: list[tuple[float, np.ndarray | None]]
    failed: list[str]
    assignments: int


def enumerate_assignments(h: highspy.Highs, milp: Milp, objectives: list[tuple[np.ndarray, float]],
                          run: Callable[[highspy.Highs], None], time_limit_s: float | None, start: float
                          ) -> Enumerated:
    """Maximise each ``(c, offset)`` over ``milp`` with every assignment of its binaries fixed in ``h`` (its LP
    relaxation, passed already; HiGHS minimises, so costs are negated); ``run(h)`` solves; the time limit counts
    from ``start`` (``time.perf_counter()``)."""
    bins = np.flatnonzero(milp.integrality).astype(np.int32)
    idx = np.arange(milp.num_cols, dtype=np.int32)
    best: list[tuple[float, np.ndarray | None]] = [(-math.inf, None)] * len(objectives)
    failed = [""] * len(objectives)
    count = 0
    for bits in itertools.product((0.0, 1.0), repeat=bins.size):
        lo = np.maximum(milp.col_lower[bins], bits)
        hi = np.minimum(milp.col_upper[bins], bits)
        if np.any(lo > hi):
            continue
        h.changeColsBounds(bins.size, bins, lo, hi)
        count += 1
        for k, (c, offset) in enumerate(objectives):
            if time_limit_s is not None and time.perf_counter() - start > time_limit_s:
                failed[k] = failed[k] or "time limit"
                continue
            h.changeColsCost(milp.num_cols, idx, -np.asarray(c, dtype=np.float64))
            h.changeObjectiveOffset(-float(offset))
            run(h)
            status = h.getModelStatus()
            if status == highspy.HighsModelStatus.kInfeasible:
                break  # the same feasible set for every objective: the next assignment
            if status != highspy.HighsModelStatus.kOptimal:
                failed[k] = failed[k] or h.modelStatusToString(status)
                continue
            value = -float(h.getInfo().objective_function_value)
            if value > best[k][0]:
                best[k] = (value, np.asarray(h.getSolution().col_value, dtype=np.float64))
    return Enumerated(best, failed, count)
