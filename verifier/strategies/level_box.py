"""The level-set plan's outer box: a proven bounding box B of ``{x in H : V(x) <= level}`` (step 1 of
``verifier.strategies.level_set``), as tight as the level set's own extents.

Proof by homogeneity (V bias-free): a point x of H outside B with ``V(x) <= level`` would leave B through a
face ``x_j = b_j`` inside H at ``t x``, t < 1, where ``V(t x) = t V(x) < level``; so B is an outer box when the
dual bound of ``min V`` on every such face exceeds ``(1 + FACE_MARGIN) level`` (``failed_faces``).

1. A candidate: ``BOX_SAFETY`` times the extent of sampled points of the level set, intersected with H; a
   face that fails moves out (at most ``MAX_REFINEMENTS`` rounds).  The samples can miss the level set's
   long directions by far (platoon_n3: the followers' faces moved out to 16 and 32 times the sampled
   extent, where the level set reaches 4.8 to 6.7 times it).
2. Tightened (``extents``): in the proven box, the largest and smallest ``x_j`` subject to ``V(x) <= level``,
   one small MILP each (V's neurons that only raise V relaxed, which leaves the feasible x exactly
   ``{V <= level}``); each face moves in to ``1 + TIGHT_MARGIN`` times that dual bound, and the tighter box
   is proven by the same face MILPs (a face at ``(1 + d)`` times the true extent has ``min V >= (1 + d)
   level`` by homogeneity, far above ``FACE_MARGIN``).  Where a face of it fails, the box of step 1 is kept.

A tighter box gives the level-set MILP tighter bounds on every neuron, but not always a smaller tree
(issue 34, BENCHMARKS.md, median over 7 HiGHS seeds: platoon_n3's decrease 3,124 nodes in the box of step 1,
955 in the tightened box; platoon_n5's 57 and 137), so ``outer_boxes`` returns both and the level-set plan
races them.
Every face MILP is solved in units where B is about 1 in every block and ``V' = V / level``; no primal value
of HiGHS is trusted, only dual bounds.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from verifier.compiled.problem import Problem
from verifier.encoding.sublevel_model import coordinate_extremes, sublevel_milp
from verifier.options import VerifyOptions
from verifier.solvers.highs_backend import HighsSolver, SolveOptions
from verifier.solvers.subproblem import PROVEN
from verifier.strategies.level_units import ScaledLoop, block_scales, level_points, scale_groups, scaled_loop

BOX_SAFETY = 2.0
"""The outer box's candidate is this times the sampled extent of the level set; a face that fails grows by it."""
FACE_MARGIN = 1e-6
"""A face of the candidate box counts when its proven min of V' = V / level is > 1 + this (HiGHS's
tolerances are 1e-9 in these units)."""
MAX_REFINEMENTS = 8
"""Rounds of the outer box at most (each moves the failed faces out by ``BOX_SAFETY``)."""
TIGHT_MARGIN = 1e-3
"""The tightened box's faces sit this far (relative) beyond the proven extents of the level set."""


def _units(problem: Problem, groups: list[np.ndarray], box_lo: np.ndarray, box_hi: np.ndarray, level: float,
           pts: np.ndarray) -> tuple[np.ndarray, ScaledLoop]:
    """The powers of two ``D`` of the box ``[box_lo, box_hi]`` and the loop in those units."""
    D = block_scales(groups, np.maximum(np.maximum(-box_lo, box_hi), np.finfo(float).tiny))
    return D, scaled_loop(problem, box_lo, box_hi, D, level, np.clip(pts, box_lo, box_hi) / D)


def failed_faces(problem: Problem, lower: np.ndarray, upper: np.ndarray, box: tuple[np.ndarray, np.ndarray],
                 level: float, pts: np.ndarray, options: VerifyOptions, deadline: float | None
                 ) -> list[tuple[int, float]]:
    """The faces ``(j, b_j)`` of ``box`` inside ``H = [lower, upper]`` (not at 0) where ``min V > (1 +
    FACE_MARGIN) level`` is not proven; an empty list proves ``box`` an outer box of the level set."""
    D, loop = _units(problem, scale_groups(problem), box[0], box[1], level, pts)
    milp = sublevel_milp(loop.lyapunov, loop.lower, loop.upper, options.encoding, deadline)
    solver = HighsSolver(options.execution.verbose)
    failed: list[tuple[int, float]] = []
    for j in range(problem.state_dim):
        for b, h in ((loop.lower[j], lower[j]), (loop.upper[j], upper[j])):
            if b == 0.0 or b * D[j] == h:  # on H's boundary (or at 0): no point of H leaves B there
                continue
            col_lo, col_hi = milp.col_lower.copy(), milp.col_upper.copy()
            col_lo[j] = col_hi[j] = b
            left = None if deadline is None else max(deadline - time.perf_counter(), 1e-3)
            res = solver.solve(dataclasses.replace(milp, col_lower=col_lo, col_upper=col_hi),
                               SolveOptions(time_limit_s=left, threads=options.execution.threads))
            if res.status not in PROVEN or res.upper_bound is None or not -res.upper_bound > 1.0 + FACE_MARGIN:
                failed.append((j, b * D[j]))
    return failed


def extents(problem: Problem, box: tuple[np.ndarray, np.ndarray], level: float, pts: np.ndarray,
            options: VerifyOptions, deadline: float | None) -> tuple[np.ndarray, np.ndarray] | None:
    """Proven bounds ``(lo, hi)`` of every ``x_j`` over ``{x in box : V(x) <= level}`` (``box`` an outer box):
    dual bounds of one re-costed MILP, in the problem's units; None where one is not proven."""
    n = problem.state_dim
    D, loop = _units(problem, scale_groups(problem), box[0], box[1], level, pts)
    milp = sublevel_milp(loop.lyapunov, loop.lower, loop.upper, options.encoding, deadline, at_most=1.0)
    left = None if deadline is None else max(deadline - time.perf_counter(), 1e-3)
    results = coordinate_extremes(milp, [(j, side) for j in range(n) for side in (True, False)],
                                  HighsSolver(options.execution.verbose),
                                  SolveOptions(time_limit_s=left, threads=options.execution.threads))
    bounds = np.array([np.nan if r.status not in PROVEN or r.upper_bound is None else r.upper_bound
                       for r in results]).reshape(n, 2)
    if not np.all(np.isfinite(bounds)) or np.any(bounds < 0.0):  # x = 0 is feasible: both bounds >= 0
        return None
    return -bounds[:, 1] * D, bounds[:, 0] * D


def outer_box(problem: Problem, lower: np.ndarray, upper: np.ndarray, level: float, options: VerifyOptions,
              deadline: float | None = None) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """A proven outer box B of ``{x in H : V(x) <= level}``, ``H = [lower, upper]`` around 0, V bias-free
    (module doc): ``(lo, hi, notes)``, shapes ``(n,)``, in the problem's units, the tightest proven.  Raises
    ``ValueError`` when no box is proven."""
    boxes, notes = outer_boxes(problem, lower, upper, level, options, deadline)
    return boxes[0][0], boxes[0][1], notes


def outer_boxes(problem: Problem, lower: np.ndarray, upper: np.ndarray, level: float, options: VerifyOptions,
                deadline: float | None = None) -> tuple[list[tuple[np.ndarray, np.ndarray]], list[str]]:
    """The proven outer boxes of ``outer_box``: the tightened one first, then the box of step 1 where the two
    differ (``verifier.strategies.level_set`` races the level-set MILP in both: neither has the smaller tree on
    every certificate); and the notes."""
    pts = level_points(problem, lower, upper, level)
    if not pts.size:
        raise ValueError("no sampled point of the level set lies in H")
    box_lo = np.maximum(-BOX_SAFETY * np.abs(pts).max(axis=0), lower)
    box_hi = np.minimum(BOX_SAFETY * np.abs(pts).max(axis=0), upper)
    notes: list[str] = []
    for round_ in range(MAX_REFINEMENTS):
        failed = failed_faces(problem, lower, upper, (box_lo, box_hi), level, pts, options, deadline)
        if not failed:
            tight = _tightened(problem, lower, upper, (box_lo, box_hi), level, pts, options, deadline, notes)
            same = np.array_equal(tight[0], box_lo) and np.array_equal(tight[1], box_hi)
            return ([tight] if same else [tight, (box_lo, box_hi)]), notes
        # a face that failed moves out by BOX_SAFETY^(round + 1), so a level set far more elongated than the
        # samples show (rows of V differing by 1e-6, issue 19) is reached in a few rounds; in the last round
        # it moves to H's own bound, where no face is needed (so the plan never fails for want of a box)
        last = round_ >= MAX_REFINEMENTS - 2
        notes.append(f"outer box: {len(failed)} face(s) with min V <= the level moved out")
        grow = BOX_SAFETY ** (round_ + 1)
        for j, b in failed:
            if b > 0.0:
                box_hi[j] = upper[j] if last else min(grow * b, upper[j])
            else:
                box_lo[j] = lower[j] if last else max(grow * b, lower[j])
    raise ValueError(
        f"no outer box of the level set proven in {MAX_REFINEMENTS} rounds: the face MILPs could not separate the "
        "level set from a face at HiGHS's resolution (1e-9) in units with one scale per vehicle block (V's rows "
        "differ too much in scale within a block); a V whose rows differ by less (1e6 is resolved), or a "
        "separable V proven compositionally, would make it provable")


def _tightened(problem: Problem, lower: np.ndarray, upper: np.ndarray, box: tuple[np.ndarray, np.ndarray],
               level: float, pts: np.ndarray, options: VerifyOptions, deadline: float | None, notes: list[str]
               ) -> tuple[np.ndarray, np.ndarray]:
    """``box`` (proven) moved in to ``1 + TIGHT_MARGIN`` times the level set's proven extents, if that box is
    proven too (module doc, step 2); else ``box``.  Says which in ``notes``."""
    try:
        ext = extents(problem, box, level, pts, options, deadline)
        if ext is None:
            notes.append("outer box: the level set's extents not proven; the sampled box kept")
            return box
        # a face at 0 inside H could not be proven by homogeneity: keep the box's face where an extent is 0
        lo = np.where(ext[0] < 0.0, np.maximum(box[0], (1.0 + TIGHT_MARGIN) * ext[0]), box[0])
        hi = np.where(ext[1] > 0.0, np.minimum(box[1], (1.0 + TIGHT_MARGIN) * ext[1]), box[1])
        if failed_faces(problem, lower, upper, (lo, hi), level, pts, options, deadline):
            notes.append("outer box: the box at the level set's extents not proven; the sampled box kept")
            return box
    except ValueError as exc:  # the tighter box's units not exact (scaled_loop): the proven box stands
        notes.append(f"outer box: the level set's extents not used ({exc}); the sampled box kept")
        return box
    return lo, hi
