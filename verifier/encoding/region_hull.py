"""The convex hull of a small controller copy's graph, as extra rows: a multi-neuron relaxation.

The neuron-by-neuron big-M rows (appendix C) relax each neuron and the clamp's two ReLUs separately,
so the LP relaxation of ``u = pi(x)`` is far looser than the convex hull of the graph ``{(x, pi(x)) : x in
box}``, which is the best any relaxation of the copy alone can be (Anderson et al. 2020 reach it neuron by
neuron with exponentially many rows; here it is reached for the whole copy at once, as the multi-neuron
relaxations do: Singh et al. 2019 k-ReLU, Mueller et al. 2022 PRIMA).  For a copy of few inputs:

* ``regions``: its *linear regions* on the box, the polytopes ``P_k`` on which every unstable neuron keeps
  one sign (and, for the clamp, ``r <= l``, ``l <= r <= u`` or ``r >= u``), where ``pi(x) = G_k x + g_k``;
  enumerated layer by layer, a region split on a neuron only where both signs occur on it (the range of
  the pre-activation over the region's vertices; a sign is dropped only where it is at least
  ``SIGN_MARGIN`` on the other side), so every point of the box lies in some closed region, on which its
  formula is exact.  Vertices are the meets of n unit rows; rows meeting at a sine below ``PARALLEL_SINE``
  count as parallel, and a feasible meet at a sine below ``ILL_SINE`` (a vertex placed inaccurately)
  gives the copy no facets at all.
* ``graph_facets``: ``pi`` is affine on each region, so the graph's hull is the hull of the regions'
  vertices' images; its facets (the planes through 3 of them with all on one side: a facet of a 3-D
  polytope holds 3 affinely independent vertices) are the rows ``F [x; u] <= c``, each checked on all
  those points and its right-hand side raised to the largest value found plus ``FACET_PAD``: valid by
  construction.
* ``add_graph_facets``: the rows linking a copy's input expression and its encoded output.

The binaries and the big-M rows stay (the MILP is exact as before); the rows only cut the relaxation.
Used where it is small: at most ``MAX_INPUTS`` inputs and ``MAX_REGIONS`` regions.  Measured (BENCHMARKS.md,
issue 34): platoon_n3's controller (2 inputs, 16 regions, 15 facets per copy) takes its decrease
(``verify --condition decrease``) from 13,485 nodes to 2,909.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations
from typing import TYPE_CHECKING

import numpy as np

from verifier.encoding.milp import Expr, MilpBuilder
from verifier.encoding.operators import Clamp

if TYPE_CHECKING:
    from verifier.compiled.problem import CompiledNetwork

MAX_INPUTS = 2
MAX_POINTS = 120
"""The hull's facets are found among the planes through every 3 of the graph's vertices (C(120, 3) at most)."""
MAX_REGIONS = 64
FACET_PAD = 1e-9
"""Each facet's right-hand side is raised by this, relative to its terms' size (rounding in the vertices)."""
SIGN_MARGIN = 1e-9
"""A neuron's sign is taken as fixed on a region only where its LP range stays this far (relative to the
scale of its pre-activation) from 0; else the region is split (a split at a measure-zero piece is exact)."""


@dataclass(frozen=True)
class Region:
    """``{x : H x <= h}`` (inside the box) on which the copy's output is ``G x + g``; shapes ``(r, n)``,
    ``(r,)``, ``(m, n)``, ``(m,)``."""

    H: np.ndarray
    h: np.ndarray
    G: np.ndarray
    g: np.ndarray


def _range(H: np.ndarray, h: np.ndarray, lo: np.ndarray, hi: np.ndarray, w: np.ndarray
           ) -> tuple[float, float] | None:
    """``(min, max)`` of ``w @ x`` over ``{H x <= h, lo <= x <= hi}`` (at its vertices); None where it has none."""
    V = _vertices(H, h, lo, hi)
    if not V.size:
        return None
    values = V @ w
    return float(values.min()), float(values.max())


def regions(layers: tuple[tuple[np.ndarray, np.ndarray], ...], negative_slope: float, clamp: Clamp | None,
            lo: np.ndarray, hi: np.ndarray) -> list[Region] | None:
    """The linear regions of ``clamp(net(x))`` on ``[lo, hi]`` (module doc); None beyond ``MAX_REGIONS``."""
    a = negative_slope
    n = lo.shape[0]
    # a partial region: constraints (H, h) and the current layer's input as M x + m
    todo = [(np.zeros((0, n)), np.zeros(0), np.eye(n), np.zeros(n))]
    for k, (W, b) in enumerate(layers):
        last = k == len(layers) - 1
        nxt = []
        for H, h, M, m in todo:
            Z, z0 = W @ M, W @ m + b
            if last:
                nxt.append((H, h, Z, z0))
                continue
            parts = [(H, h, np.zeros_like(Z), np.zeros_like(z0))]  # rows of sigma(z) filled per neuron
            for i in range(Z.shape[0]):
                if not Z[i].any():  # a constant neuron (e.g. a zero row): sigma(z0) exactly, no split
                    for _, _, _, s0 in parts:
                        s0[i] = max(z0[i], a * z0[i])
                    continue
                split = []
                for H2, h2, S, s0 in parts:
                    rng = _range(H2, h2, lo, hi, Z[i])
                    if rng is None:
                        continue
                    zlo, zhi = rng[0] + z0[i], rng[1] + z0[i]
                    tol = SIGN_MARGIN * (1.0 + np.abs(Z[i]) @ np.maximum(np.abs(lo), np.abs(hi)) + abs(z0[i]))
                    for positive in (True, False):
                        if (positive and zhi < -tol) or (not positive and zlo > tol):
                            continue
                        slope = 1.0 if positive else a
                        S2, s2 = S.copy(), s0.copy()
                        S2[i], s2[i] = slope * Z[i], slope * z0[i]
                        if zlo > tol or zhi < -tol:  # one sign on the whole region: no new row
                            split.append((H2, h2, S2, s2))
                            continue
                        row, rhs = (-Z[i], z0[i]) if positive else (Z[i], -z0[i])  # z >= 0, resp. z <= 0
                        split.append((np.vstack([H2, row]), np.append(h2, rhs), S2, s2))
                parts = split
                if len(parts) + len(nxt) > MAX_REGIONS:
                    return None
            nxt.extend(parts)
        todo = nxt
    out = []
    for H, h, G, g in todo:
        if clamp is None:
            out.append(Region(H, h, G, g))
            continue
        pieces = [(H, h, G.copy(), g.copy())]
        for j in range(G.shape[0]):
            cl, cu = float(clamp.lower[j]), float(clamp.upper[j])
            split = []
            for H2, h2, G2, g2 in pieces:
                rng = _range(H2, h2, lo, hi, G2[j])
                if rng is None:
                    continue
                rlo, rhi = rng[0] + g2[j], rng[1] + g2[j]
                for side in ("low", "mid", "high"):
                    if (side == "low" and rlo > cl) or (side == "high" and rhi < cu) or (
                            side == "mid" and (rhi < cl or rlo > cu)):
                        continue
                    H3, h3, G3, g3 = H2, h2, G2.copy(), g2.copy()
                    if side == "low":  # r <= cl: pi_j = cl
                        H3, h3 = np.vstack([H2, G2[j]]), np.append(h2, cl - g2[j])
                        G3[j], g3[j] = 0.0, cl
                    elif side == "high":  # r >= cu: pi_j = cu
                        H3, h3 = np.vstack([H2, -G2[j]]), np.append(h2, g2[j] - cu)
                        G3[j], g3[j] = 0.0, cu
                    elif rlo < cl or rhi > cu:  # cl <= r <= cu, where the clamp can act
                        H3 = np.vstack([H2, -G2[j], G2[j]])
                        h3 = np.append(h2, [g2[j] - cl, cu - g2[j]])
                    split.append((H3, h3, G3, g3))
            pieces = split
        out.extend(Region(*p) for p in pieces)
        if len(out) > MAX_REGIONS:
            return None
    return out


class IllConditionedError(ValueError):
    """Two rows of a region meet at an angle too small to place their vertex accurately."""


PARALLEL_SINE = 1e-13
"""Unit rows whose (n x n) determinant is below this are taken as parallel: where such rows meet inside
the box, their offsets agree to ``1e-13`` times its size, far inside ``FACET_PAD``."""
ILL_SINE = 1e-6
"""Between ``PARALLEL_SINE`` and this, a vertex is too ill-conditioned: no facets (``IllConditionedError``)."""


def _vertices(H: np.ndarray, h: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The vertices of ``{H x <= h} & [lo, hi]`` (shape ``(v, n)``): every ``n`` of its rows (scaled to unit
    norm) met as equalities, kept where the point satisfies all rows to ``1e-9`` relative (small n only:
    ``MAX_INPUTS``).  Raises ``IllConditionedError`` where n rows meet at a tiny angle (module doc)."""
    n = lo.shape[0]
    A = np.vstack([H, np.eye(n), -np.eye(n)])
    c = np.concatenate([h, hi, -lo])
    norm = np.linalg.norm(A, axis=1)
    if np.any((norm == 0.0) & (c < 0.0)):  # a row 0 <= c < 0: empty
        return np.zeros((0, n))
    A, c = A[norm > 0.0] / norm[norm > 0.0, None], c[norm > 0.0] / norm[norm > 0.0]
    scale = 1.0 + np.abs(A) @ np.maximum(np.abs(lo), np.abs(hi)) + np.abs(c)
    idx = np.array(list(combinations(range(A.shape[0]), n)))
    M = A[idx]  # (k, n, n): every n rows
    det = np.abs(np.linalg.det(M))
    ok = det >= PARALLEL_SINE
    if not ok.any():
        return np.zeros((0, n))
    P = np.linalg.solve(M[ok], c[idx[ok]][..., None])[..., 0]
    feasible = np.all(P @ A.T - c <= 1e-9 * scale, axis=1)
    if np.any(feasible & (det[ok] < ILL_SINE)):
        raise IllConditionedError("two rows of a linear region meet at a tiny angle")
    return np.unique(np.clip(P[feasible], lo, hi), axis=0)


def supporting_planes(P: np.ndarray) -> np.ndarray:
    """The facet planes of the convex hull of the points ``P`` (shape ``(p, d)``, d <= 3), as rows ``[a, b]``
    with ``a @ p <= b`` for every point: each plane through d of the points that has all of them on one side
    (to ``1e-12`` relative), oriented outwards, normalised and deduplicated; shape ``(f, d + 1)``."""
    d = P.shape[1]
    if d == 1:
        return np.array([[1.0, P.max()], [-1.0, -P.min()]])
    idx = np.array(list(combinations(range(P.shape[0]), d)))
    D = P[idx[:, 1:]] - P[idx[:, :1]]  # (k, d - 1, d): the edges from each subset's first point
    A = np.linalg.svd(D)[2][:, -1, :]  # a normal of each subset's plane (the null space of its edges)
    b = np.einsum("kd,kd->k", A, P[idx[:, 0]])
    side = P @ A.T - b  # (p, k)
    tol = 1e-12 * (1.0 + np.abs(P).max() * np.abs(A).sum(axis=1) + np.abs(b))
    below, above = np.all(side <= tol, axis=0), np.all(side >= -tol, axis=0)
    rows = np.vstack([np.column_stack([A[below], b[below]]), -np.column_stack([A[above], b[above]])])
    rows /= np.abs(rows[:, :-1]).max(axis=1, keepdims=True)
    return np.unique(np.round(rows, 12), axis=0)


def graph_facets(regs: list[Region], lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Linear inequalities ``F [x; pi] <= c`` of the convex hull of the graph of pi over ``[lo, hi]``
    (shapes ``(f, n + m)``, ``(f,)``), valid by construction: pi is affine on each region, so its graph there
    is the hull of its vertices' images, and every row is checked on all those points and its right-hand
    side raised to the largest value found, plus ``FACET_PAD`` relative.  Coordinates fixed by the box (a
    face) are left out of the hull (their coefficients are 0).  Rows that do not involve pi (the box's own
    sides) are dropped.  None beyond 3 free dimensions or ``MAX_POINTS`` vertices."""
    n = lo.shape[0]
    P = np.vstack([np.hstack([V, V @ reg.G.T + reg.g]) for reg in regs
                   if (V := _vertices(reg.H, reg.h, lo, hi)).size])
    P = np.unique(P, axis=0)
    keep = np.concatenate([lo < hi, np.ones(P.shape[1] - n, bool)])
    if keep.sum() > 3 or P.shape[0] > MAX_POINTS:
        return None
    planes = supporting_planes(P[:, keep])
    F = np.zeros((planes.shape[0], P.shape[1]))
    F[:, keep] = planes[:, :-1]
    F = F[np.abs(F[:, n:]).max(axis=1) > 0.0]
    if not F.size:
        return None
    c = (P @ F.T).max(axis=0)  # each row's largest value on the graph's points
    c = c + FACET_PAD * (1.0 + np.abs(F) @ np.abs(P).max(axis=0) + np.abs(c))
    return F, c


def _key(net: CompiledNetwork, lo: np.ndarray, hi: np.ndarray) -> bytes:
    """The exact bytes of a copy's weights, slope, clamp and box (two copies with equal keys have equal facets)."""
    parts = [W.tobytes() + b.tobytes() for W, b in net.layers]
    if net.clamp is not None:
        parts.append(net.clamp.lower.tobytes() + net.clamp.upper.tobytes())
    return b"|".join([*parts, np.float64(net.negative_slope).tobytes(), lo.tobytes(), hi.tobytes()])


_FACETS: dict[bytes, tuple[np.ndarray, np.ndarray] | None] = {}
CACHE_SIZE = 512
"""Facets kept per process (by exact key): the faces and slabs of one plan share most copies' boxes."""


def facets_of(net: CompiledNetwork, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """``graph_facets`` of ``net`` on ``[lo, hi]`` (None: too many inputs or regions, an ill-conditioned
    region, or no facet involving the output), cached."""
    if lo.shape[0] > MAX_INPUTS:
        return None
    key = _key(net, lo, hi)
    if key in _FACETS:  # (threads: two may compute the same entry; both results are equal)
        return _FACETS.get(key)
    try:
        regs = regions(net.layers, net.negative_slope, net.clamp, lo, hi)
        facets = None if regs is None else graph_facets(regs, lo, hi)
    except IllConditionedError:
        facets = None
    if len(_FACETS) >= CACHE_SIZE:
        _FACETS.clear()
    _FACETS[key] = facets
    return facets


def add_graph_facets(builder: MilpBuilder, net: CompiledNetwork, x: Expr, u: Expr, lo: np.ndarray,
                     hi: np.ndarray) -> int:
    """Add ``graph_facets`` rows linking ``x`` (the copy's input expression, box ``[lo, hi]``) and ``u`` (its
    encoded output); returns the number of rows (0 where the copy is too large or its hull flat)."""
    facets = facets_of(net, lo, hi)
    if facets is None:
        return 0
    F, c = facets
    n = lo.shape[0]
    builder.add_constraints(x.affine(F[:, :n]) + u.affine(F[:, n:]), -np.inf, c)
    return F.shape[0]
