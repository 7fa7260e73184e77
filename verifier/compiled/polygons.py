"""The certificate's ``robust_set`` compiled: every vehicle's polygon, its vertices and what follows from them.

``P_i = {z : C z <= b_i}`` (``C`` (m, 2), ``b_i`` (m,) > 0, bounded: ``verifier.model.vehicle_polytopes``).
Because the origin lies strictly inside, P_i is the polar of the convex hull of the points ``c_j / b_ij``:
an edge of that hull between consecutive hull points a, b is a vertex of P_i, the solution of
``c_a z = b_ia, c_b z = b_ib``; a facet whose point is not on the hull is redundant.  The vertices are thus
found in ``O(m log m)`` per vehicle, exactly up to float64 rounding (a 2 x 2 solve), and every linear
function's maximum over P_i is its maximum over them: the box containment, the start scale and the spacing
range are exact up to that rounding, which ``verifier.claims.robust_set`` allows for (``GEOMETRY_TOL``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from verifier.model.vehicle_polytopes import VehiclePolytopes


def _hull(points: np.ndarray) -> np.ndarray:
    """Indices of the convex hull of ``points`` (k, 2), counter-clockwise, collinear and repeated points
    dropped (Andrew's monotone chain)."""
    order = np.lexsort((points[:, 1], points[:, 0]))

    def chain(idx: np.ndarray) -> list[int]:
        out: list[int] = []
        for k in idx:
            while len(out) >= 2:
                o, a = points[out[-2]], points[out[-1]]
                cross = (a[0] - o[0]) * (points[k, 1] - o[1]) - (a[1] - o[1]) * (points[k, 0] - o[0])
                if cross > 0.0:
                    break
                out.pop()
            out.append(int(k))
        return out

    lower, upper = chain(order), chain(order[::-1])
    return np.array(lower[:-1] + upper[:-1], dtype=np.int64)


VERTEX_TOL = 1e-12
"""A vertex is kept only within this share of the offsets' scale of every facet (float64 rounding)."""


def polygon_vertices(C: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The vertices of ``{z : C z <= b}`` (module doc): shape (k, 2), counter-clockwise.  ``C`` (m, 2),
    ``b`` (m,) > 0, bounded (the model's validators).  Two facets whose points ``c_j / b_j`` coincide up to
    rounding (the same half-plane twice) meet in an ill-conditioned 2 x 2 solve; every vertex is therefore
    checked against every facet, and where one fails the vertices are found by brute force instead (every
    pair of facets, kept where inside): never a point outside the polygon."""
    hull = _hull(C / b[:, None])
    a, nxt = hull, np.roll(hull, -1)
    M = np.stack([C[a], C[nxt]], axis=1)  # (k, 2, 2): rows c_a, c_b
    rhs = np.stack([b[a], b[nxt]], axis=1)
    ok = np.abs(np.linalg.det(M)) > 1e-12 * np.abs(M).max(axis=(1, 2)) ** 2
    V = np.linalg.solve(M[ok], rhs[ok][:, :, None])[:, :, 0]
    if V.shape[0] >= 3 and _inside(C, b, V).all():
        return V
    return _brute_force(C, b)


def _inside(C: np.ndarray, b: np.ndarray, V: np.ndarray) -> np.ndarray:
    """Rows of V (k, 2) inside ``{C z <= b}`` up to ``VERTEX_TOL`` of the scale: (k,) bool."""
    scale = float(np.abs(b).max()) + float((np.abs(V) @ np.abs(C).T).max(initial=0.0))
    return np.all(V @ C.T - b <= VERTEX_TOL * scale, axis=1)


def _brute_force(C: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Every pair of facets' intersection kept where inside, ordered by angle about their mean: (k, 2)."""
    i, j = np.triu_indices(C.shape[0], 1)
    M = np.stack([C[i], C[j]], axis=1)
    ok = np.abs(np.linalg.det(M)) > 1e-12 * np.abs(M).max(axis=(1, 2)) ** 2
    V = np.linalg.solve(M[ok], np.stack([b[i][ok], b[j][ok]], axis=1)[:, :, None])[:, :, 0]
    V = V[_inside(C, b, V)]
    centre = V.mean(axis=0)
    return V[np.argsort(np.arctan2(V[:, 1] - centre[1], V[:, 0] - centre[0]))]


@dataclass(frozen=True)
class VehicleSets:
    """The compiled product set: ``C`` (m, 2), ``b`` (N, m), ``vertices[i]`` (k_i, 2) of P_i."""

    C: np.ndarray
    b: np.ndarray
    vertices: tuple[np.ndarray, ...]

    @classmethod
    def from_model(cls, model: VehiclePolytopes) -> VehicleSets:
        C, b = model.arrays()
        return cls(C, b, tuple(polygon_vertices(C, row) for row in b))

    @property
    def vehicles(self) -> int:
        return int(self.b.shape[0])

    def extent(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lo, hi)``, each (N, 2): the smallest and largest e_p [m] and e_v [m/s] over each P_i."""
        lo = np.stack([v.min(axis=0) for v in self.vertices])
        hi = np.stack([v.max(axis=0) for v in self.vertices])
        return lo, hi

    def slack(self, X: np.ndarray) -> np.ndarray:
        """``max_ij (c_j . x_i - b_ij)`` at rows of X (batch, 2N): <= 0 inside P: shape (batch,)."""
        Z = np.atleast_2d(np.asarray(X, dtype=np.float64)).reshape(-1, self.vehicles, 2)
        return (np.einsum("bnk,mk->bnm", Z, self.C) - self.b[None]).max(axis=(1, 2))

    def start_scales(self, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
        """Per vehicle the largest s with ``s [lower_i, upper_i]`` inside P_i (exact: the box's corners):
        ``min_j b_ij / max_corner c_j . corner``; shape (N,).  ``lower``, ``upper`` (2N,) with lower < 0 < upper."""
        lo, hi = lower.reshape(-1, 2), upper.reshape(-1, 2)
        C = self.C[None]  # (1, m, 2)
        reach = np.maximum(C * lo[:, None, :], C * hi[:, None, :]).sum(axis=2)  # (N, m) > 0
        return (self.b / reach).min(axis=1)
