"""A controller copy that is a function of one scalar, encoded by its exact piecewise-linear graph.

When a bias-free controller network's first layer has rank one (every non-zero row a multiple ``c_j w``
of one row ``w``), the network reads the input only through ``zeta = w . x``, and, being bias-free
and piecewise linear, is positively homogeneous in it: ``r(zeta) = rho_plus zeta`` for ``zeta >= 0`` and
``rho_minus zeta`` for ``zeta <= 0``, with ``rho_plus = r(1)`` and ``rho_minus = -r(-1)`` from the float64
forward pass.  With its clamp ``[l, u]``, ``pi = clamp(r)`` is piecewise linear in ``zeta`` with at most four
pieces on ``[zeta_lo, zeta_hi]`` (breakpoints at 0 and where ``r`` meets ``l`` or ``u``).  The mirrored
controllers of the committed checkpoints (``--mirrored-controller``) have this form.

``encode`` writes the graph of ``pi`` over ``[zeta_lo, zeta_hi]`` with the incremental (delta) formulation
(Dantzig 1960; Vielma et al. 2010, "Mixed-integer models for nonseparable piecewise-linear optimization"):
points ``t_0 < ... < t_m`` with values ``p_s = pi(t_s)``,

    zeta = t_0 + sum_s (t_s - t_{s-1}) d_s,   pi = p_0 + sum_s (p_s - p_{s-1}) d_s,
    1 >= d_1 >= b_1 >= d_2 >= b_2 >= ... >= b_{m-1} >= d_m >= 0,   b binary,

which is exact at integral b (the d's fill the segments in order) and whose LP relaxation is the convex
hull of the graph, far tighter than the chained big-M rows of the network's neurons and the clamp's two
ReLUs, with ``m - 1`` binaries (at most 3) instead of one per unstable neuron plus two for the clamp.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from verifier.encoding.milp import Expr, MilpBuilder
from verifier.encoding.operators import Affine, Clamp, EncodingStats, LeakyReLU

RANK_ONE_RTOL = 1e-14
"""How exactly the first layer's rows must be multiples ``c_j w`` of its largest row: to rounding (the
exact power-of-two rescaling of ``verifier.compiled.scaling`` keeps the rows proportional but ``c_j`` is computed),
far below HiGHS's feasibility tolerance of 1e-9; every solver point is re-checked on the network itself."""


@dataclass(frozen=True)
class Univariate:
    """``pi(x) = clamp(r(w . x))`` with ``r(zeta) = rho_plus zeta`` (zeta >= 0), ``rho_minus zeta`` (zeta <= 0)."""

    w: np.ndarray
    rho_plus: float
    rho_minus: float
    clamp: Clamp | None

    def value(self, zeta: np.ndarray) -> np.ndarray:
        """``pi`` as a function of ``zeta`` (float64, shape of ``zeta``)."""
        zeta = np.asarray(zeta, dtype=np.float64)
        r = np.where(zeta >= 0.0, self.rho_plus * zeta, self.rho_minus * zeta)
        return r if self.clamp is None else np.clip(r, self.clamp.lower[0], self.clamp.upper[0])

    def breakpoints(self, zeta_lo: float, zeta_hi: float) -> np.ndarray:
        """The points ``t_0 = zeta_lo < ... < t_m = zeta_hi`` between which ``pi`` is affine."""
        inner = [0.0]
        if self.clamp is not None:
            lo, hi = float(self.clamp.lower[0]), float(self.clamp.upper[0])
            for rho, side in ((self.rho_plus, 1.0), (self.rho_minus, -1.0)):
                for limit in (lo, hi):
                    if rho != 0.0:
                        t = limit / rho
                        if t * side > 0.0:
                            inner.append(t)
        pts = [zeta_lo, *[t for t in inner if zeta_lo < t < zeta_hi], zeta_hi]
        return np.unique(np.asarray(pts, dtype=np.float64))


def unclamped_range(form: Univariate) -> tuple[float, float]:
    """The interval of zeta (containing 0) on which the clamp is inactive, ``l <= r(zeta) <= u`` (ends may be
    infinite).  On each side of 0 ``r`` is linear, so the set is ``[zeta_minus, 0] U [0, zeta_plus]``."""
    if form.clamp is None:
        return -np.inf, np.inf
    lo, hi = float(form.clamp.lower[0]), float(form.clamp.upper[0])
    if not lo <= 0.0 <= hi:
        raise ValueError("the clamp does not contain 0")
    rp, rm = form.rho_plus, form.rho_minus
    plus = hi / rp if rp > 0.0 else (lo / rp if rp < 0.0 else np.inf)
    minus = lo / rm if rm > 0.0 else (hi / rm if rm < 0.0 else -np.inf)
    return float(minus), float(plus)


def univariate_form(layers: tuple[tuple[np.ndarray, np.ndarray], ...], negative_slope: float,
                    clamp: Clamp | None) -> Univariate | None:
    """The ``Univariate`` form of a scalar, bias-free network whose first layer has rank one (multiples of its
    largest row, to ``RANK_ONE_RTOL``), else None."""
    if layers[-1][0].shape[0] != 1 or any(np.any(b != 0.0) for _, b in layers):
        return None
    if clamp is not None and clamp.lower.shape[0] != 1:
        return None
    W0 = layers[0][0]
    norms = np.abs(W0).max(axis=1)
    if not norms.any():
        return None
    w = W0[int(np.argmax(norms))]
    k = int(np.argmax(np.abs(w)))
    c = W0[:, k] / w[k]
    if not np.allclose(c[:, None] * w[None, :], W0, rtol=RANK_ONE_RTOL, atol=0.0):
        return None
    act = LeakyReLU(negative_slope)

    def r(zeta: float) -> float:
        y = act.forward(c[None, :] * zeta)
        for j, (W, b) in enumerate(layers[1:]):
            y = Affine(W, b).forward(y)
            if j < len(layers) - 2:
                y = act.forward(y)
        return float(y[0, 0])

    if len(layers) == 1:  # r = w . x itself (c = [1])
        return Univariate(w, 1.0, 1.0, clamp)
    return Univariate(w, r(1.0), -r(-1.0), clamp)


def encode(builder: MilpBuilder, form: Univariate, x: Expr, x_lower: np.ndarray, x_upper: np.ndarray,
           stats: EncodingStats, zeta_range: tuple[float, float] | None = None
           ) -> tuple[Expr, tuple[np.ndarray, np.ndarray], tuple[float, float]]:
    """``pi(x)`` (a 1-row expression) for ``x`` in ``[x_lower, x_upper]``, its bounds and zeta's bounds
    (module doc: the incremental formulation).  ``zeta_range``: zeta is restricted to it too (the row
    ``zeta = t_0 + ...`` keeps it in ``[t_0, t_m]``; a range that misses the box's makes the MILP
    infeasible)."""
    w = form.w
    zeta = x.affine(w[None, :])
    zeta_lo = float(np.maximum(w, 0.0) @ x_lower + np.minimum(w, 0.0) @ x_upper)
    zeta_hi = float(np.maximum(w, 0.0) @ x_upper + np.minimum(w, 0.0) @ x_lower)
    if zeta_range is not None:
        zeta_lo, zeta_hi = max(zeta_lo, zeta_range[0]), min(zeta_hi, zeta_range[1])
        zeta_hi = max(zeta_hi, zeta_lo)
    t = form.breakpoints(zeta_lo, zeta_hi)
    p = form.value(t)
    bounds = (np.array([p.min()]), np.array([p.max()]))
    m = t.size - 1
    stats.neurons += 1
    if m == 0:  # zeta fixed to one value
        builder.add_constraints(zeta, t[0], t[0])
        return Expr.constant(p[:1]), bounds, (zeta_lo, zeta_hi)
    d = builder.add_vars(np.zeros(m), np.ones(m))
    b = builder.add_binaries(m - 1)
    if m > 1:
        builder.add_constraints(d.rows(slice(1, None)) + b.scale(-1.0), -np.inf, 0.0)  # d_{s+1} <= b_s
        builder.add_constraints(b + d.rows(slice(0, m - 1)).scale(-1.0), -np.inf, 0.0)  # b_s <= d_s
    builder.add_constraints(zeta + d.affine(-np.diff(t)[None, :]), t[0], t[0])
    stats.unstable += m - 1
    out = d.affine(np.diff(p)[None, :], np.array([p[0]]))
    return out, bounds, (zeta_lo, zeta_hi)
