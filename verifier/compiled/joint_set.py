"""The joint polytope ``robust_set`` (``verifier.model.joint_polytope``) compiled: certified extents and points.

``P = {x : C x <= b}`` (``C`` (m, n), ``b`` (m,) > 0, n = 2N).  The extent of coordinate k over P comes from
the LP ``max x_k`` (``verifier.model.joint_polytope.coordinate_lps``) made sound by its dual: for ``y >= 0``
and ``r = e_k - C^T y`` (the dual's residual), every x in P has ``x_k = y . C x + r . x <= y . b + |r|_1 R``,
``R = max_k |x_k|`` over P.  With ``B = max_k y_k . b`` and ``rho = max_k |r_k|_1 < 1``, ``R <= B / (1 - rho)``,
so the bounds hold without trusting the LP solver's tolerances (float64 rounding of the dot products is added,
outwards).  The LPs' optima are vertices of P up to the solver's tolerance; ``pull_inside`` makes any point a
point strictly inside P by scaling it towards 0 (the origin is interior).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from verifier.model.joint_polytope import JointPolytope

UNIT = 2.0 ** -53
PULL = 1.0 - 2.0 ** -30
"""Points are pulled this far beyond P's boundary towards 0 (strictly inside: every offset > 0)."""


def certified_extent(C: np.ndarray, b: np.ndarray, duals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` (n,) with ``lo_k <= x_k <= hi_k`` on P (module doc), from the duals (2n, m) of the LPs
    ``max +x_k``, ``max -x_k`` (rows 2k, 2k+1).  Raises ``ValueError`` where the duals certify nothing."""
    n, m = C.shape[1], C.shape[0]
    target = np.zeros((2 * n, n))
    target[0::2] = np.eye(n)
    target[1::2] = -np.eye(n)
    resid = target - duals @ C  # (2n, n)
    value = duals @ b
    rnd = (m + 2) * UNIT * (np.abs(duals) @ np.abs(b)) * 2.0  # the dot product's rounding, twice over
    ell1 = np.abs(resid).sum(axis=1) + (m + 2) * UNIT * (np.abs(duals) @ np.abs(C)).sum(axis=1) * 2.0
    rho = float(ell1.max())
    if not rho < 0.5:
        raise ValueError(f"robust_set: the coordinate LPs' duals certify no bound (residual {rho:.3g})")
    R = float((value + rnd).max()) / (1.0 - rho) * (1.0 + 4 * UNIT)
    bound = (value + rnd + ell1 * R) * (1.0 + 4 * UNIT)
    return -bound[1::2], bound[0::2]


def pull_inside(C: np.ndarray, b: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Rows of X (k, n) scaled towards 0 until strictly inside ``{C x <= b}`` (``PULL`` beyond its boundary, the
    origin interior): (k, n)."""
    X = np.atleast_2d(np.asarray(X, dtype=np.float64))
    reach = X @ C.T  # (k, m)
    ratio = np.where(reach > 0.0, b / np.where(reach > 0.0, reach, 1.0), np.inf).min(axis=1)
    return X * (np.minimum(ratio, 1.0) * PULL)[:, None]


@dataclass(frozen=True)
class JointSet:
    """The compiled joint polytope: ``C`` (m, n), ``b`` (m,), certified extents ``lo``, ``hi`` (n,), the LPs'
    optima ``points`` (2n, n), pulled strictly inside P."""

    C: np.ndarray
    b: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    points: np.ndarray

    @classmethod
    def from_model(cls, model: JointPolytope) -> JointSet:
        C, b = model.arrays()
        lps = model.lps()
        lo, hi = certified_extent(C, b, lps.duals)
        return cls(C, b, lo, hi, pull_inside(C, b, lps.points))

    @property
    def vehicles(self) -> int:
        return int(self.C.shape[1] // 2)

    def slack(self, X: np.ndarray) -> np.ndarray:
        """``max_j (c_j . x - b_j)`` at rows of X (batch, n): <= 0 inside P; shape (batch,)."""
        return (np.atleast_2d(np.asarray(X, dtype=np.float64)) @ self.C.T - self.b).max(axis=1)

    def pull_inside(self, X: np.ndarray) -> np.ndarray:
        """``pull_inside`` on this P."""
        return pull_inside(self.C, self.b, X)

    def samples(self, count: int, seed: int, steps: int = 20) -> np.ndarray:
        """``count`` seeded hit-and-run points of P (``steps`` moves of ``count`` chains from 0, each along a
        random direction to a uniform point of its chord), pulled strictly inside: (count, n)."""
        rng = np.random.default_rng(seed)
        X = np.zeros((count, self.C.shape[1]))
        for _ in range(steps):
            D = rng.standard_normal(X.shape)
            cd, slack = D @ self.C.T, self.b - X @ self.C.T  # (count, m); slack >= 0
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = slack / cd
            up = np.where(cd > 0.0, ratio, np.inf).min(axis=1)
            down = np.where(cd < 0.0, ratio, -np.inf).max(axis=1)
            t = down + (up - down) * rng.random(count)
            X = X + t[:, None] * D
        return self.pull_inside(X)

    def start_scale(self, lower: np.ndarray, upper: np.ndarray, vehicle: int | None = None) -> float:
        """The largest s with ``s [lower, upper]`` inside P (exact at the box's corners: ``min_j b_j /
        sum_k max(c_jk lower_k, c_jk upper_k)``), rounded down; ``vehicle`` (0-based): only that vehicle's box,
        every other coordinate at 0.  ``lower``, ``upper`` (n,) with lower < 0 < upper."""
        C = self.C
        if vehicle is not None:
            keep = np.zeros(C.shape[1], dtype=bool)
            keep[2 * vehicle: 2 * vehicle + 2] = True
            C = np.where(keep[None, :], C, 0.0)
        reach = np.maximum(C * lower[None, :], C * upper[None, :]).sum(axis=1)  # (m,) >= 0
        with np.errstate(divide="ignore"):
            s = float(np.where(reach > 0.0, self.b / np.where(reach > 0.0, reach, 1.0), np.inf).min())
        return s * (1.0 - (C.shape[1] + 4) * UNIT)
