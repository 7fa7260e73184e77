"""How networks become MILP constraints (the paper's appendix): leaky ReLU, clamp, l1 norm.

Every encoder takes the builder, an input ``Expr`` and sound bounds, and returns the output ``Expr``.
Stable neurons (bounds on one side of 0) get no binary and no variable: they are affine in their input.
An unstable neuron ``y = max(a z, z)`` with ``l < 0 < u`` gets a variable ``y`` and a binary ``d``:

    y >= z,   y >= a z,   y <= a z + (1 - a) u d,   y <= z - (1 - a) l (1 - d)      (appendix C)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from verifier.bounds import interval_affine, interval_leaky_relu, lp_tighten
from verifier.milp import Expr, MilpBuilder
from verifier.results import BoundsMethod


@dataclass
class EncodingStats:
    """Counts over one MILP: neurons seen, binaries for unstable neurons, unstable neurons encoded
    without a binary (exact convex relaxation), LPs solved for bounds."""

    neurons: int = 0
    unstable: int = 0
    lps: int = 0
    stable_by_lp: int = 0
    convex_relaxed: int = 0
    shared_binaries: int = 0
    layer_bounds: list[tuple[str, np.ndarray, np.ndarray]] = field(default_factory=list)


@dataclass
class Encoder:
    """Encodes networks into ``builder`` with bounds from ``method`` (see ``verifier.bounds``);
    ``reduce_binaries`` allows binary-free last layers where the objective's sign makes them exact and
    shared phase binaries between parallel neurons (False: one binary per unstable neuron, the paper's)."""

    builder: MilpBuilder
    method: BoundsMethod = "lp"
    reduce_binaries: bool = True
    stats: EncodingStats = field(default_factory=EncodingStats)

    def bounds(self, z: Expr, ibp: tuple[np.ndarray, np.ndarray], name: str) -> tuple[np.ndarray, np.ndarray]:
        """Sound bounds of ``z``: IBP, intersected with symbolic and LP bounds when the method asks."""
        lo, hi = ibp
        if self.method in ("symbolic", "lp"):
            slo, shi = self.builder.interval(z)
            lo, hi = np.maximum(lo, slo), np.minimum(hi, shi)
        if self.method == "lp":
            unstable = np.flatnonzero((lo < 0.0) & (hi > 0.0))
            before = unstable.size
            lo, hi, solved = lp_tighten(self.builder, z, lo, hi, unstable)
            self.stats.lps += solved
            self.stats.stable_by_lp += before - int(((lo < 0.0) & (hi > 0.0)).sum())
        hi = np.maximum(hi, lo)
        self.stats.layer_bounds.append((name, lo, hi))
        return lo, hi

    def leaky_relu(
        self, z: Expr, lo: np.ndarray, hi: np.ndarray, slope: float, convex_ok: np.ndarray | None = None
    ) -> Expr:
        """``y = max(slope z, z)`` elementwise, exact given ``lo <= z <= hi``.

        ``convex_ok[i]`` True means the maximised objective is non-increasing in ``y_i`` and ``y_i`` feeds
        nothing else: then ``y_i >= z_i, y_i >= slope z_i`` alone is exact (the optimum pushes ``y_i`` down
        onto the convex ``sigma(z_i)``), and the neuron needs no binary.
        """
        k = z.size
        self.stats.neurons += k
        scale = np.where(hi <= 0.0, slope, 1.0)
        y = z.scale(scale)
        unstable = np.flatnonzero((lo < 0.0) & (hi > 0.0))
        if unstable.size == 0:
            return y
        b = self.builder
        lb, ub = lo[unstable], hi[unstable]
        zu = z.rows(unstable)
        yv = b.add_vars(np.maximum(slope * lb, lb), ub)
        b.add_constraints(yv + zu.scale(-1.0), 0.0, np.inf)
        b.add_constraints(yv + zu.scale(-slope), 0.0, np.inf)
        need = np.ones(unstable.size, bool) if convex_ok is None else ~convex_ok[unstable]
        self.stats.unstable += int(need.sum())
        self.stats.convex_relaxed += int((~need).sum())
        if need.any():
            rows = np.flatnonzero(need)
            yb, zb = yv.rows(rows), zu.rows(rows)
            lbn, ubn = lb[rows], ub[rows]
            d = self._phase_indicators(zb) if self.reduce_binaries else b.add_binaries(rows.size)
            b.add_constraints(yb + zb.scale(-slope) + d.scale(-(1.0 - slope) * ubn), -np.inf, 0.0)
            b.add_constraints(yb + zb.scale(-1.0) + d.scale(-(1.0 - slope) * lbn), -np.inf, -(1.0 - slope) * lbn)
        n = b.num_cols
        coef = y.padded(n).copy()
        const = y.const.copy()
        coef[unstable] = yv.padded(n)
        const[unstable] = 0.0
        return Expr(coef, const)

    def _phase_indicators(self, z: Expr) -> Expr:
        """One binary ``d_i`` per row (``d_i = 1`` iff ``z_i >= 0``), shared between rows whose
        pre-activations are positive multiples of each other (``d_j = d_i``) or negative ones
        (``d_j = 1 - d_i``, e.g. the ``sigma(w x), sigma(-w x)`` pairs of |w x|).  Sound: at ``z = 0`` both
        phases give the same ``y``, elsewhere the phases of such rows are equal or opposite."""
        n = self.builder.num_cols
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
        d_own = self.builder.add_binaries(own.size)
        slot = np.full(z.size, -1)
        slot[own] = np.arange(own.size)
        coef = np.zeros((z.size, self.builder.num_cols))
        const = np.zeros(z.size)
        D = d_own.padded(self.builder.num_cols)
        for i in range(z.size):
            k = slot[i] if owner[i] < 0 else slot[owner[i]]
            if sign[i] > 0:
                coef[i] = D[k]
            else:  # opposite phase: 1 - d
                coef[i], const[i] = -D[k], 1.0
        self.stats.shared_binaries += z.size - own.size
        return Expr(coef, const)

    def network(
        self,
        layers: list[tuple[np.ndarray, np.ndarray]],
        slope: float,
        x: Expr,
        x_lo: np.ndarray,
        x_hi: np.ndarray,
        name: str,
        objective_sign: float | None = None,
    ) -> tuple[Expr, tuple[np.ndarray, np.ndarray]]:
        """Encode ``net(x)``; ``[x_lo, x_hi]`` bounds ``x`` (IBP starts there).

        ``objective_sign``: for a scalar network whose output enters the maximised objective only as
        ``objective_sign * net(x)`` (with ``self.reduce_binaries``), last-layer neurons whose output weight
        makes the objective non-increasing in them get no binary (see ``leaky_relu``).
        Returns the output expression and its bounds.
        """
        lo, hi = x_lo, x_hi
        for k, (W, b) in enumerate(layers):
            z = x.affine(W, b)
            zlo, zhi = self.bounds(z, interval_affine(W, b, lo, hi), f"{name}.layers[{k}]")
            if k == len(layers) - 1:
                return z, (zlo, zhi)
            convex_ok = None
            if self.reduce_binaries and objective_sign is not None and k == len(layers) - 2:
                convex_ok = objective_sign * layers[-1][0][0] <= 0.0
            x = self.leaky_relu(z, zlo, zhi, slope, convex_ok)
            lo, hi = interval_leaky_relu(zlo, zhi, slope)
        raise AssertionError("unreachable: a network has at least one layer")

    def clamp(
        self, r: Expr, lo: np.ndarray, hi: np.ndarray, lower: np.ndarray, upper: np.ndarray
    ) -> tuple[Expr, tuple[np.ndarray, np.ndarray]]:
        """``clamp(r, lower, upper) = upper - relu(upper - (relu(r - lower) + lower))`` (appendix A).

        Rows whose bounds ``[lo, hi]`` already lie inside ``[lower, upper]`` cost nothing.
        """
        s = self.leaky_relu(r + Expr.constant(-lower), lo - lower, hi - lower, 0.0) + Expr.constant(lower)
        s_lo, s_hi = np.maximum(lo, lower), np.maximum(hi, lower)
        t_lo, t_hi = upper - s_hi, upper - s_lo
        t = self.leaky_relu(s.scale(-1.0) + Expr.constant(upper), t_lo, t_hi, 0.0)
        out = t.scale(-1.0) + Expr.constant(upper)
        return out, (np.minimum(s_lo, upper), np.minimum(s_hi, upper))

    def l1_norm(self, x: Expr, lo: np.ndarray, hi: np.ndarray) -> Expr:
        """``||x||_1`` as a 1-row expression (appendix B): ``t_i = |x_i|`` with a binary where needed."""
        k = x.size
        sign = np.where(hi <= 0.0, -1.0, 1.0)
        t = x.scale(sign)
        mixed = np.flatnonzero((lo < 0.0) & (hi > 0.0))
        if mixed.size:
            b = self.builder
            lb, ub = lo[mixed], hi[mixed]
            xm = x.rows(mixed)
            tv = b.add_vars(np.zeros(mixed.size), np.maximum(-lb, ub))
            a = b.add_binaries(mixed.size)
            b.add_constraints(tv + xm.scale(-1.0), 0.0, np.inf)  # t >= x
            b.add_constraints(tv + xm, 0.0, np.inf)  # t >= -x
            b.add_constraints(tv + xm.scale(-1.0) + a.scale(-2.0 * lb), -np.inf, -2.0 * lb)  # t <= x + 2l(a-1)
            b.add_constraints(tv + xm + a.scale(-2.0 * ub), -np.inf, 0.0)  # t <= 2ua - x
            n = b.num_cols
            coef = t.padded(n).copy()
            const = t.const.copy()
            coef[mixed] = tv.padded(n)
            const[mixed] = 0.0
            t = Expr(coef, const)
            self.stats.unstable += mixed.size
        return t.affine(np.ones((1, k)))
