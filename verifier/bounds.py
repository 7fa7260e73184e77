"""Where pre-activation bounds come from: interval arithmetic (IBP) and LP tightening.

Three sound sources, intersected (each is an over-approximation, so their intersection is one too):

* ``interval_affine``: interval bound propagation through ``W y + b`` (Gowal et al. 2018), the paper's
  choice; layer by layer from the input box.
* ``MilpBuilder.interval``: intervals of the MILP's affine expressions over its columns ("symbolic":
  stable neurons are eliminated, so correlations through them and through ``A x + B u`` are kept).
* ``lp_tighten``: the LP relaxation of the partial MILP minimised and maximised per unstable neuron
  (progressive: only neurons that the cheaper bounds leave unstable are solved).
"""

from __future__ import annotations

import logging

import highspy
import numpy as np

from verifier.highs_backend import new_highs, run_highs
from verifier.milp import Expr, MilpBuilder

log = logging.getLogger(__name__)

# LP optima are exact only up to HiGHS's feasibility tolerances; widen every LP bound by this much
# (absolute + relative) so the bound stays sound.
LP_BOUND_PAD = 1e-7


def interval_affine(W: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of ``W y + b`` for ``lo <= y <= hi``; shapes ``(out, in)``, ``(out,)``, ``(in,)``."""
    pos, neg = np.maximum(W, 0.0), np.minimum(W, 0.0)
    return pos @ lo + neg @ hi + b, pos @ hi + neg @ lo + b


def interval_leaky_relu(lo: np.ndarray, hi: np.ndarray, slope: float) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of ``max(slope * z, z)`` (monotone) for ``lo <= z <= hi``."""
    return np.maximum(slope * lo, lo), np.maximum(slope * hi, hi)


def ibp_network(
    layers: list[tuple[np.ndarray, np.ndarray]], slope: float, lo: np.ndarray, hi: np.ndarray
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Pre-activation bounds of every layer (the last is the output's), by IBP from the box [lo, hi]."""
    out = []
    for k, (W, b) in enumerate(layers):
        zl, zu = interval_affine(W, b, lo, hi)
        out.append((zl, zu))
        if k < len(layers) - 1:
            lo, hi = interval_leaky_relu(zl, zu, slope)
    return out


def _highs_lp(builder: MilpBuilder) -> highspy.Highs:
    model = builder.build(Expr.constant(np.zeros(1)))
    h = new_highs()
    h.setOptionValue("threads", 1)
    A = model.A.tocsc()
    h.passModel(
        int(model.num_cols), int(model.num_rows), int(A.nnz), int(highspy.MatrixFormat.kColwise),
        int(highspy.ObjSense.kMinimize), 0.0,
        np.zeros(model.num_cols), model.col_lower, model.col_upper, model.row_lower, model.row_upper,
        A.indptr.astype(np.int32), A.indices.astype(np.int32), A.data,
        np.zeros(model.num_cols, dtype=np.int32),  # all continuous: the LP relaxation
    )
    return h


def lp_tighten(
    builder: MilpBuilder, expr: Expr, lo: np.ndarray, hi: np.ndarray, which: np.ndarray
) -> tuple[np.ndarray, np.ndarray, int]:
    """Tighten ``[lo, hi]`` of the rows ``which`` of ``expr`` with the LP relaxation of the model so far.

    Returns the new ``(lo, hi)`` and the number of LPs solved.  A row is skipped once it is stable
    (after its lower bound is found >= 0 its upper bound is not needed to decide stability, and vice
    versa), which is the progressive part.  Failed LPs leave the bound unchanged.
    """
    lo, hi = lo.copy(), hi.copy()
    if which.size == 0:
        return lo, hi, 0
    h = _highs_lp(builder)
    n = builder.num_cols
    C = expr.padded(n)
    idx = np.arange(n, dtype=np.int32)
    solved = 0
    for i in which:
        for sign in (1.0, -1.0):  # min z, then max z (as min -z)
            if lo[i] >= 0.0 or hi[i] <= 0.0:
                break
            h.changeColsCost(n, idx, sign * C[i])
            run_highs(h)
            solved += 1
            if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
                log.debug("LP bound for row %d ended %s", i, h.modelStatusToString(h.getModelStatus()))
                continue
            val = sign * h.getInfo().objective_function_value + expr.const[i]
            pad = LP_BOUND_PAD * (1.0 + abs(val))
            if sign > 0:
                lo[i] = max(lo[i], val - pad)
            else:
                hi[i] = min(hi[i], val + pad)
    return lo, hi, solved
