"""Where pre-activation bounds come from, and which method uses which (this module does not import a solver).

Three sound sources, intersected (each is an over-approximation, so their intersection is one too):

* IBP: interval bound propagation through each operator (``verifier.encoding.operators``, Gowal et al. 2018),
  the paper's choice; layer by layer from the input box (``ibp_network``).  Where a layer's
  pre-activations come in exact mirrored pairs ``z_j = -z_k`` (the ``sigma(w x), sigma(-w x)`` pairs of
  ``|w x|`` and of mirrored controllers), ``paired_interval`` bounds the next layer with each pair's
  joint, one-dimensional range instead of two independent intervals (exact per pair, so never looser).
* symbolic: ``MilpBuilder.interval``, intervals of the MILP's affine expressions over its columns
  (stable neurons are eliminated, so correlations through them and through ``A x + B u`` are kept).
* LP: ``lp_tighten``, the LP relaxation of the partial MILP minimised and maximised per unstable neuron
  (progressive: only neurons that the cheaper bounds leave unstable are solved), through any solver that
  implements the small ``LpSolver`` protocol (``verifier.solvers.highs_backend.HighsSolver`` does).

``method`` ``ibp`` uses the first, ``symbolic`` the first two, ``lp`` all three (``tighten``).
"""

from __future__ import annotations

import logging
import time
from typing import Protocol

import numpy as np

from verifier.encoding.milp import Expr, Milp, MilpBuilder
from verifier.encoding.operators import EncodingStats, LeakyReLU, interval_affine, unstable_rows
from verifier.options import BoundsMethod

log = logging.getLogger(__name__)

# LP optima are exact only up to the solver's feasibility tolerances; widen every LP bound by this much
# (absolute + relative) so the bound stays sound.
LP_BOUND_PAD = 1e-7


class LpRelaxation(Protocol):
    """An LP opened once and re-solved with new costs."""

    def minimize(self, cost: np.ndarray) -> float | None:
        """``min cost @ v`` (cost of shape ``(num_cols,)``); None when the solve did not end optimal."""
        ...


class LpSolver(Protocol):
    """What LP tightening needs from a solver."""

    def solve_lp(self, milp: Milp) -> LpRelaxation:
        """The LP relaxation of ``milp`` (integrality dropped; its objective is ignored)."""
        ...


def ibp_network(layers: list[tuple[np.ndarray, np.ndarray]], negative_slope: float, lower: np.ndarray,
                upper: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Pre-activation bounds of every layer (the last is the output's), by IBP from ``[lower, upper]``."""
    act = LeakyReLU(negative_slope)
    out = []
    for k, (W, b) in enumerate(layers):
        zl, zu = interval_affine(W, b, lower, upper)
        out.append((zl, zu))
        if k < len(layers) - 1:
            lower, upper = act.interval(zl, zu)
    return out


def mirror_groups(z: Expr) -> tuple[np.ndarray, np.ndarray]:
    """``owner[i]`` and ``sign[i]`` (+-1) with ``z_i = sign[i] z_owner[i]`` exactly, as affine forms (equal or
    exactly negated coefficient rows and constants, no tolerance); an owner is its own (``sign`` 1)."""
    C = np.hstack([z.coef, z.const[:, None]])
    first: dict[bytes, int] = {}
    owner = np.arange(z.size)
    sign = np.ones(z.size)
    for i, row in enumerate(C):
        j = first.get((-row + 0.0).tobytes())
        if j is not None:
            owner[i], sign[i] = j, -1.0
            continue
        j = first.get((row + 0.0).tobytes())
        if j is not None:
            owner[i] = j
            continue
        first[(row + 0.0).tobytes()] = i
    return owner, sign


def paired_interval(W: np.ndarray, b: np.ndarray, z: Expr, zlo: np.ndarray, zhi: np.ndarray,
                    negative_slope: float) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of ``W sigma(z) + b`` given ``zlo <= z <= zhi``, with the members of each ``mirror_groups``
    group bounded jointly; shapes ``(out, k)``, ``(out,)``, ``z`` of size k.

    A group ``z_j = s_j zeta`` (``s_j = +-1``) contributes ``h(zeta) = sum_j W_ij sigma(s_j zeta)``, linear with
    slope ``p = P - a M`` for ``zeta >= 0`` and ``q = a P - M`` for ``zeta <= 0`` (``P``, ``M``: the sums of
    ``W_ij`` over the members with ``s_j = +1``, ``-1``), so its range over ``[zeta_lo, zeta_hi]`` is spanned
    by ``h`` at the two ends and ``h(0) = 0`` (exactly 0, when 0 is in the range).  The groups are then
    added as independent intervals, as IBP does: sound, and exact for a single group (e.g.
    ``sigma(w x) + sigma(-w x) = (1 - a) |w x| >= 0``, whose IBP lower bound is negative).  The end
    values are widened by ``1e-12`` relative to the sum of the ``|W_ij|`` times ``|zeta|`` (rounding)."""
    a = negative_slope
    owner, sign = mirror_groups(z)
    owners = np.unique(owner)
    slot = np.searchsorted(owners, owner)
    # zeta's range: the owner's bounds, intersected with each member's (negated for s = -1)
    zeta_lo = np.full(owners.size, -np.inf)
    zeta_hi = np.full(owners.size, np.inf)
    np.maximum.at(zeta_lo, slot, np.where(sign > 0, zlo, -zhi))
    np.minimum.at(zeta_hi, slot, np.where(sign > 0, zhi, -zlo))
    zeta_hi = np.maximum(zeta_hi, zeta_lo)
    G = np.zeros((owners.size, z.size))
    Gp, Gm = G.copy(), G.copy()
    Gp[slot[sign > 0], np.flatnonzero(sign > 0)] = 1.0
    Gm[slot[sign < 0], np.flatnonzero(sign < 0)] = 1.0
    P, M = W @ Gp.T, W @ Gm.T  # (out, groups)
    mass = np.abs(W) @ (Gp + Gm).T
    p, q = P - a * M, a * P - M

    def h(t: np.ndarray) -> np.ndarray:
        return np.where(t >= 0.0, p * t, q * t)

    pad_lo = 1e-12 * mass * np.abs(zeta_lo)
    pad_hi = 1e-12 * mass * np.abs(zeta_hi)
    h_lo, h_hi = h(zeta_lo[None, :]), h(zeta_hi[None, :])
    low = np.minimum(h_lo - pad_lo, h_hi - pad_hi)
    high = np.maximum(h_lo + pad_lo, h_hi + pad_hi)
    spans_zero = (zeta_lo <= 0.0) & (zeta_hi >= 0.0)
    low = np.where(spans_zero[None, :], np.minimum(low, 0.0), low)
    high = np.where(spans_zero[None, :], np.maximum(high, 0.0), high)
    return low.sum(axis=1) + b, high.sum(axis=1) + b


def lp_tighten(builder: MilpBuilder, expr: Expr, lower: np.ndarray, upper: np.ndarray, which: np.ndarray,
               solver: LpSolver, deadline: float | None = None) -> tuple[np.ndarray, np.ndarray, int]:
    """Tighten ``[lower, upper]`` of the rows ``which`` of ``expr`` with the LP relaxation of the model so far.

    Returns the new ``(lower, upper)`` and the number of LPs solved.  A row is skipped once it is stable
    (after its lower bound is found >= 0 its upper bound is not needed to decide stability, and vice
    versa), which is the progressive part.  Failed LPs leave the bound unchanged, and so does running
    past ``deadline`` (``time.perf_counter()``): the remaining rows keep their (sound) bounds.
    """
    lower, upper = lower.copy(), upper.copy()
    if which.size == 0:
        return lower, upper, 0
    lp = solver.solve_lp(builder.build(Expr.constant(np.zeros(1))))
    C = expr.padded(builder.num_cols)
    solved = 0
    for i in which:
        if deadline is not None and time.perf_counter() >= deadline:
            break
        for sign in (1.0, -1.0):  # min z, then max z (as min -z)
            if lower[i] >= 0.0 or upper[i] <= 0.0:
                break
            opt = lp.minimize(sign * C[i])
            solved += 1
            if opt is None:
                log.debug("LP bound for row %d not proven; the bound stays", i)
                continue
            val = sign * opt + expr.const[i]
            pad = LP_BOUND_PAD * (1.0 + abs(val))
            if sign > 0:
                lower[i] = max(lower[i], val - pad)
            else:
                upper[i] = min(upper[i], val + pad)
    return lower, upper, solved


def tighten(method: BoundsMethod, builder: MilpBuilder, z: Expr, ibp: tuple[np.ndarray, np.ndarray],
            solver: LpSolver, stats: EncodingStats, deadline: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Sound bounds of ``z``: its IBP bounds, intersected with the symbolic and LP bounds as ``method`` asks.

    Past ``deadline`` (a ``time.perf_counter()`` value) the LP step is skipped: the looser bounds are still
    sound, and the time limit holds."""
    lower, upper = ibp
    if method in ("symbolic", "lp"):
        slo, shi = builder.interval(z)
        lower, upper = np.maximum(lower, slo), np.minimum(upper, shi)
    if method == "lp" and (deadline is None or time.perf_counter() < deadline):
        unstable = unstable_rows(lower, upper)
        lower, upper, solved = lp_tighten(builder, z, lower, upper, unstable, solver, deadline)
        stats.lps += solved
        stats.stable_by_lp += unstable.size - unstable_rows(lower, upper).size
    return lower, np.maximum(upper, lower)
