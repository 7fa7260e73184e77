"""The dataset D of Algorithm 1: states that violated a Lyapunov condition, with neighbourhoods.

Points are kept as a float64 array (size, 2N), oldest dropped first beyond ``max_size``.  Under the robust
claim (issue 30) a counterexample is a pair (x, d): ``disturbance_dim`` p > 0 keeps beside each point its
disturbance ``d = (a_0 [m/s^2], w_1..w_N [m/s])`` (shape ``(size, p)``; NaN: none recorded, e.g. a nominal
condition's point), so that the next fit evaluates the point at the leader acceleration that broke it.  A verifier
counterexample is added with ``neighbourhood`` points drawn uniformly from a box of half-width
``radius * (upper - lower) / 2`` around it (clipped to the box): the MILP's worst point alone is a
measure-zero target, its neighbourhood is what the next epochs must push down.
"""

from __future__ import annotations

import numpy as np


class ViolationSet:
    """D: ``add(points[, disturbances])``, ``add_neighbourhood(x, ...)``, ``sample(rng, k)``, ``sample_pairs``."""

    def __init__(self, dim: int, max_size: int = 20000, disturbance_dim: int = 0):
        self.dim = dim
        self.max_size = max_size
        self.disturbance_dim = disturbance_dim
        self.points = np.zeros((0, dim))
        self.disturbances = np.zeros((0, disturbance_dim))

    def __len__(self) -> int:
        return self.points.shape[0]

    def add(self, points: np.ndarray, disturbances: np.ndarray | None = None) -> None:
        """Append (k, dim) points (or one (dim,) point) and, where D keeps them, their disturbances: one (p,)
        for all, or (k, p); None: NaN (none recorded)."""
        points = np.atleast_2d(np.asarray(points, dtype=np.float64))
        if points.shape[1] != self.dim:
            raise ValueError(f"points have {points.shape[1]} coordinates, D holds {self.dim}")
        if disturbances is not None and self.disturbance_dim == 0:
            raise ValueError("this D keeps no disturbances (disturbance_dim 0)")
        p = self.disturbance_dim
        d = np.full((len(points), p), np.nan) if disturbances is None else \
            np.broadcast_to(np.asarray(disturbances, dtype=np.float64), (len(points), p))
        self.points = np.concatenate([self.points, points])[-self.max_size :]
        self.disturbances = np.concatenate([self.disturbances, d])[-self.max_size :]

    def add_neighbourhood(
        self,
        rng: np.random.Generator,
        x: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
        count: int,
        radius: float,
        disturbance: np.ndarray | None = None,
    ) -> None:
        """Add ``x`` and ``count`` uniform points of its neighbourhood (clipped to ``[lower, upper]``), all with
        ``x``'s ``disturbance`` (p,) where given."""
        half = radius * (upper - lower) / 2.0
        pts = rng.uniform(x - half, x + half, size=(count, self.dim))
        self.add(np.concatenate([np.asarray(x)[None, :], np.clip(pts, lower, upper)]), disturbance)

    def sample(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """``min(count, len)`` points drawn with replacement: (k, dim)."""
        if len(self) == 0:
            return np.zeros((0, self.dim))
        return self.points[rng.integers(0, len(self), size=count)]

    def sample_pairs(self, rng: np.random.Generator, count: int) -> tuple[np.ndarray, np.ndarray]:
        """``count`` (point, disturbance) pairs drawn with replacement: (k, dim) and (k, p)."""
        if len(self) == 0:
            return np.zeros((0, self.dim)), np.zeros((0, self.disturbance_dim))
        idx = rng.integers(0, len(self), size=count)
        return self.points[idx], self.disturbances[idx]

    def state(self) -> np.ndarray:
        return self.points.copy()

    def load(self, points: np.ndarray, disturbances: np.ndarray | None = None) -> None:
        self.points = np.asarray(points, dtype=np.float64).reshape(-1, self.dim)
        self.disturbances = np.full((len(self.points), self.disturbance_dim), np.nan) if disturbances is None \
            else np.asarray(disturbances, dtype=np.float64).reshape(len(self.points), self.disturbance_dim)
