"""From failed parts to real counterexamples (the compositional strategy's step 4, issue 19).

A failed part is not yet a counterexample to the claim: the pair condition is only sufficient.  So where
parts fail: first the failed parts' worst points with the other vehicles at rest, re-evaluated on the
whole platoon in float64; then exact searches on slices of the platoon, with the monolithic plan
(``verifier.strategies.monolithic``): the decrease MILP of the expanded V where only the failed pair's vehicles move,
and the positivity proof of the failing vehicle alone.  A state counts only when its float64 violation is
beyond round-off (``verifier.compiled.roundoff``).
"""

from __future__ import annotations

import numpy as np

from verifier.compiled.roundoff import is_violation
from verifier.compiled.scaling import normalised
from verifier.compiled.separable_parts import Part
from verifier.compiled.separable_problem import SeparableProblem
from verifier.kinds import Condition
from verifier.options import VerifyOptions
from verifier.results import PartResult
from verifier.solvers.deadline import deadline_left
from verifier.solvers.subproblem import BoxTask, solve_box
from verifier.strategies.monolithic import verify_condition

SLICE_TIME_LIMIT_S = 60.0
"""Seconds for each slice MILP that looks for a real counterexample after a pair condition failed (at
most the condition's time limit)."""


def _rest(problem: SeparableProblem) -> np.ndarray:
    """Every vehicle at rest (x_i = 0), clipped into its box: shape (2N,)."""
    return np.clip(np.zeros_like(problem.lower), problem.lower, problem.upper)


def candidates(problem: SeparableProblem, part: Part, res: PartResult) -> np.ndarray:
    """States x (shape (k, 2N)) built from a failed part's worst point, the other vehicles at rest:
    a pair's (y, z) at vehicles (i-1, i), a positivity point at vehicle i, for every i the part covers."""
    if res.worst_z is None or part.kind == "supply":
        return np.zeros((0, problem.state_dim))
    rows = []
    for i in part.vehicles:
        x = _rest(problem)
        x[2 * (i - 1): 2 * i] = res.worst_z
        if part.kind == "pair" and res.worst_y is not None and i >= 2:
            x[2 * (i - 2): 2 * (i - 1)] = res.worst_y
        rows.append(x)
    return np.asarray(rows)


def slice_counterexample(problem: SeparableProblem, vehicles: tuple[int, ...], options: VerifyOptions,
                         time_limit_s: float) -> tuple[np.ndarray, float] | None:
    """The decrease MILP of the expanded V on the slice where only ``vehicles`` (1-based) move and the
    others are at rest: an exact search for a state x that violates the claim (float64 re-checked by
    ``solve_box``).  Returns (x, violation > 0) or None."""
    lower, upper = problem.lower, problem.upper
    rest = _rest(problem)
    lo, hi = rest.copy(), rest.copy()
    for i in vehicles:
        sl = slice(2 * (i - 1), 2 * i)
        lo[sl], hi[sl] = lower[sl], upper[sl]
    sub = options.replace(split="none", split_after_s=None, progress=None)
    whole = problem.monolithic()
    units, nproblem = normalised(whole)  # issue 15's units (verifier.compiled.scaling)
    c = units.x_scale
    out = solve_box(nproblem, "decrease", BoxTask(lo / c, hi / c), sub, sub.claim.tolerance, time_limit_s)
    if out.violation is not None and out.violation > 0.0 and out.point is not None:
        x = np.clip(np.asarray(out.point, dtype=np.float64) * c, lower, upper)
        v = float(whole.violation("decrease", x[None, :])[0])  # re-checked in the certificate's units
        if v > 0.0:
            return x, v
    return None


def _windows(part: Part) -> list[tuple[int, ...]]:
    """Vehicle windows to search when ``part`` fails: (i-1, i) for its first and last vehicle i."""
    return [(i,) if i == 1 else (i - 1, i) for i in dict.fromkeys((part.vehicles[0], part.vehicles[-1]))]


def counterexample(problem: SeparableProblem, condition: Condition, failed: list[tuple[Part, PartResult]],
                   options: VerifyOptions, deadline: float | None) -> tuple[np.ndarray | None, float]:
    """A state that violates the claim beyond round-off, from the failed parts (module doc), and its
    violation; ``(None, -inf)`` where none was found before ``deadline``."""
    best_x, best_v = None, -np.inf

    def offer(x: np.ndarray, v: float) -> None:
        nonlocal best_x, best_v
        if v > best_v and is_violation(problem, condition, x, v):
            best_x, best_v = x, v

    for part, res in failed:
        X = candidates(problem, part, res)
        if X.shape[0]:
            v = problem.violation(condition, X)
            k = int(np.argmax(v))
            offer(X[k], float(v[k]))
    if best_x is not None:
        return best_x, best_v
    for part, _ in failed:
        left = deadline_left(deadline)
        if left is not None and left <= 1e-3:
            break
        if condition == "decrease" and part.kind == "pair":
            for window in _windows(part):
                limit = SLICE_TIME_LIMIT_S if left is None else min(SLICE_TIME_LIMIT_S, left)
                found = slice_counterexample(problem, window, options, limit)
                if found is not None:
                    offer(*found)
        elif condition == "positivity":
            i = part.vehicles[0] - 1
            limit = options.search.time_limit_s
            sub_opts = options.replace(progress=None, time_limit_s=None if left is None else min(left, limit or left))
            r = verify_condition(problem.vehicle_alone(i), "positivity", sub_opts)
            if r.counterexample is not None:
                x = _rest(problem)
                x[2 * i: 2 * i + 2] = r.counterexample
                offer(x, float(problem.violation(condition, x[None, :])[0]))
        if best_x is not None:
            break
    return best_x, best_v
