"""The operators, each in one place with its three faces side by side: the float64 ``forward`` pass,
the ``interval`` bound (IBP, Gowal et al. 2018) and the MILP ``encode`` (the paper's appendices).

* ``Affine``: ``W y + b``; costs nothing in the MILP (an affine map of the input expression).
* ``LeakyReLU``: ``sigma(z) = max(a z, z)``, ``a = negative_slope`` (0 is ReLU).  Stable neurons (bounds
  on one side of 0) get no binary and no variable.  An unstable one with ``l < 0 < u`` gets a variable
  ``y`` and a binary ``d`` (appendix C):

      y >= z,   y >= a z,   y <= a z + (1 - a) u d,   y <= z - (1 - a) l (1 - d)

* ``Clamp``: ``clamp(r, lower, upper) = upper - relu(upper - (relu(r - lower) + lower))`` (appendix A).
* ``L1Norm``: ``||x||_1`` with ``t_i = |x_i|`` and a binary per coordinate whose sign is open (appendix B).

Encoders write into a ``verifier.encoding.milp.MilpBuilder`` and count what they add in an ``EncodingStats``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from verifier.encoding.milp import Expr, MilpBuilder


@dataclass
class EncodingStats:
    """Counts over one MILP: neurons seen, binaries for unstable neurons, unstable neurons encoded
    without a binary (exact convex relaxation), LPs solved for bounds, graph-hull rows added."""

    neurons: int = 0
    unstable: int = 0
    lps: int = 0
    stable_by_lp: int = 0
    convex_relaxed: int = 0
    shared_binaries: int = 0
    graph_facets: int = 0  # rows of controller graphs' convex hulls (verifier.encoding.region_hull)
    layer_bounds: list[tuple[str, np.ndarray, np.ndarray]] = field(default_factory=list)


def unstable_rows(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Indices of the rows whose bounds straddle 0 (``lower < 0 < upper``)."""
    return np.flatnonzero((lower < 0.0) & (upper > 0.0))


@dataclass(frozen=True)
class Affine:
    """``W y + b``: ``W`` (out, in), ``b`` (out,)."""

    W: np.ndarray
    b: np.ndarray

    def forward(self, Y: np.ndarray) -> np.ndarray:
        """``Y`` (batch, in) -> (batch, out)."""
        return Y @ self.W.T + self.b

    def interval(self, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of ``W y + b`` for ``lower <= y <= upper``."""
        return interval_affine(self.W, self.b, lower, upper)

    def encode(self, y: Expr) -> Expr:
        return y.affine(self.W, self.b)


def interval_affine(W: np.ndarray, b: np.ndarray, lower: np.ndarray, upper: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of ``W y + b`` for ``lower <= y <= upper``; shapes ``(out, in)``, ``(out,)``, ``(in,)``."""
    pos, neg = np.maximum(W, 0.0), np.minimum(W, 0.0)
    return pos @ lower + neg @ upper + b, pos @ upper + neg @ lower + b


@dataclass(frozen=True)
class LeakyReLU:
    """``sigma(z) = max(negative_slope * z, z)`` elementwise (monotone)."""

    negative_slope: float

    def forward(self, Z: np.ndarray) -> np.ndarray:
        return np.maximum(Z, self.negative_slope * Z)

    def interval(self, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a = self.negative_slope
        return np.maximum(a * lower, lower), np.maximum(a * upper, upper)

    def encode(self, builder: MilpBuilder, z: Expr, lower: np.ndarray, upper: np.ndarray, stats: EncodingStats,
               convex_ok: np.ndarray | None = None, share_phases: bool = False) -> Expr:
        """``y = sigma(z)``, exact given ``lower <= z <= upper``.

        ``convex_ok[i]`` True means the maximised objective is non-increasing in ``y_i`` and ``y_i`` feeds
        nothing else: then ``y_i >= z_i, y_i >= a z_i`` alone is exact (the optimum pushes ``y_i`` down onto
        the convex ``sigma(z_i)``), and the neuron needs no binary.  ``share_phases``: parallel neurons
        share their phase binary (see ``phase_indicators``).
        """
        a = self.negative_slope
        stats.neurons += z.size
        y = z.scale(np.where(upper <= 0.0, a, 1.0))
        unstable = unstable_rows(lower, upper)
        if unstable.size == 0:
            return y
        lb, ub = lower[unstable], upper[unstable]
        zu = z.rows(unstable)
        yv = builder.add_vars(np.maximum(a * lb, lb), ub)
        builder.add_constraints(yv + zu.scale(-1.0), 0.0, np.inf)
        builder.add_constraints(yv + zu.scale(-a), 0.0, np.inf)
        need = np.ones(unstable.size, bool) if convex_ok is None else ~convex_ok[unstable]
        stats.unstable += int(need.sum())
        stats.convex_relaxed += int((~need).sum())
        if need.any():
            rows = np.flatnonzero(need)
            yb, zb = yv.rows(rows), zu.rows(rows)
            lbn, ubn = lb[rows], ub[rows]
            d = phase_indicators(builder, zb, stats) if share_phases else builder.add_binaries(rows.size)
            builder.add_constraints(yb + zb.scale(-a) + d.scale(-(1.0 - a) * ubn), -np.inf, 0.0)
            builder.add_constraints(yb + zb.scale(-1.0) + d.scale(-(1.0 - a) * lbn), -np.inf, -(1.0 - a) * lbn)
        n = builder.num_cols
        coef = y.padded(n).copy()
        const = y.const.copy()
        coef[unstable] = yv.padded(n)
        const[unstable] = 0.0
        return Expr(coef, const)


def phase_indicators(builder: MilpBuilder, z: Expr, stats: EncodingStats) -> Expr:
    """One binary ``d_i`` per row (``d_i = 1`` iff ``z_i >= 0``), shared between rows whose
    pre-activations are positive multiples of each other (``d_j = d_i``) or negative ones
    (``d_j = 1 - d_i``, e.g. the ``sigma(w x), sigma(-w x)`` pairs of |w x|).  Sound: at ``z = 0`` both
    phases give the same ``y``, elsewhere the phases of such rows are equal or opposite."""
    n = builder.num_cols
    C = np.hstack([z.padded(n), z.const[:, None]])
    scale = np.abs(C).max(axis=1, keepdims=True)
    scale[scale == 0.0] = 1.0
    key_rows = C / scale  # exact matches only: no tolerance, so no point is ever cut off
    first: dict[bytes, int] = {}
    owner = np.full(z.size, -1)
    sign = np.ones(z.size)
    for i, row in enumerate(key_rows):
        for s in (1.0, -1.0):
            j = first.get((s * row + 0.0).tobytes())
            if j is not None:
                owner[i], sign[i] = j, s
                break
        else:
            first[row.tobytes()] = i
    own = np.flatnonzero(owner < 0)
    d_own = builder.add_binaries(own.size)
    slot = np.full(z.size, -1)
    slot[own] = np.arange(own.size)
    coef = np.zeros((z.size, builder.num_cols))
    const = np.zeros(z.size)
    D = d_own.padded(builder.num_cols)
    for i in range(z.size):
        k = slot[i] if owner[i] < 0 else slot[owner[i]]
        if sign[i] > 0:
            coef[i] = D[k]
        else:  # opposite phase: 1 - d
            coef[i], const[i] = -D[k], 1.0
    stats.shared_binaries += z.size - own.size
    return Expr(coef, const)


RELU = LeakyReLU(0.0)


@dataclass(frozen=True)
class Clamp:
    """``clamp(r, lower, upper)`` elementwise; ``lower``, ``upper`` of shape ``(out,)``."""

    lower: np.ndarray
    upper: np.ndarray

    def forward(self, R: np.ndarray) -> np.ndarray:
        return np.clip(R, self.lower, self.upper)

    def interval(self, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.clip(lower, self.lower, self.upper), np.clip(upper, self.lower, self.upper)

    def encode(self, builder: MilpBuilder, r: Expr, lower: np.ndarray, upper: np.ndarray, stats: EncodingStats,
               share_phases: bool = False) -> tuple[Expr, tuple[np.ndarray, np.ndarray]]:
        """``upper - relu(upper - (relu(r - lower) + lower))`` given ``lower <= r <= upper`` (the bounds of
        ``r``, not the clamp's); returns the output and its bounds.  Rows whose bounds already lie inside
        the clamp's limits cost nothing."""
        cl, cu = self.lower, self.upper
        s = RELU.encode(builder, r + Expr.constant(-cl), lower - cl, upper - cl, stats,
                        share_phases=share_phases) + Expr.constant(cl)
        s_lo, s_hi = np.maximum(lower, cl), np.maximum(upper, cl)
        t = RELU.encode(builder, s.scale(-1.0) + Expr.constant(cu), cu - s_hi, cu - s_lo, stats,
                        share_phases=share_phases)
        out = t.scale(-1.0) + Expr.constant(cu)
        return out, (np.minimum(s_lo, cu), np.minimum(s_hi, cu))


class L1Norm:
    """``||x||_1`` of each row."""

    @staticmethod
    def forward(X: np.ndarray) -> np.ndarray:
        """``X`` (batch, n) -> (batch, 1)."""
        return np.abs(X).sum(axis=1, keepdims=True)

    @staticmethod
    def interval(lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        low = np.where((lower < 0.0) & (upper > 0.0), 0.0, np.minimum(np.abs(lower), np.abs(upper)))
        return np.array([low.sum()]), np.array([np.maximum(np.abs(lower), np.abs(upper)).sum()])

    @staticmethod
    def encode(builder: MilpBuilder, x: Expr, lower: np.ndarray, upper: np.ndarray, stats: EncodingStats) -> Expr:
        """A 1-row expression: ``t_i = |x_i|``, with a binary ``a_i`` where the sign is open."""
        k = x.size
        t = x.scale(np.where(upper <= 0.0, -1.0, 1.0))
        mixed = unstable_rows(lower, upper)
        if mixed.size:
            lb, ub = lower[mixed], upper[mixed]
            xm = x.rows(mixed)
            tv = builder.add_vars(np.zeros(mixed.size), np.maximum(-lb, ub))
            a = builder.add_binaries(mixed.size)
            builder.add_constraints(tv + xm.scale(-1.0), 0.0, np.inf)  # t >= x
            builder.add_constraints(tv + xm, 0.0, np.inf)  # t >= -x
            builder.add_constraints(tv + xm.scale(-1.0) + a.scale(-2.0 * lb), -np.inf, -2.0 * lb)  # t <= x + 2l(a-1)
            builder.add_constraints(tv + xm + a.scale(-2.0 * ub), -np.inf, 0.0)  # t <= 2ua - x
            n = builder.num_cols
            coef = t.padded(n).copy()
            const = t.const.copy()
            coef[mixed] = tv.padded(n)
            const[mixed] = 0.0
            t = Expr(coef, const)
            stats.unstable += mixed.size
        return t.affine(np.ones((1, k)))


def network_forward(layers: list[tuple[np.ndarray, np.ndarray]], negative_slope: float, X: np.ndarray) -> np.ndarray:
    """``net(X)``: ``X`` (batch, in) -> (batch, out); leaky ReLU after every layer but the last."""
    act = LeakyReLU(negative_slope)
    Y = X
    for k, (W, b) in enumerate(layers):
        Y = Affine(W, b).forward(Y)
        if k < len(layers) - 1:
            Y = act.forward(Y)
    return Y
