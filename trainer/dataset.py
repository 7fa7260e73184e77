"""The dataset D of Algorithm 1: states that violated a Lyapunov condition, with neighbourhoods.

Points are kept as a float64 array (size, 2N), oldest dropped first beyond ``max_size``.  A verifier
counterexample is added with ``neighbourhood`` points drawn uniformly from a box of half-width
``radius * (upper - lower) / 2`` around it (clipped to the box): the MILP's worst point alone is a
measure-zero target, its neighbourhood is what the next epochs must push down.
"""

from __future__ import annotations

import numpy as np


class ViolationSet:
    """D: ``add(points)``, ``add_neighbourhood(x, ...)``, ``sample(rng, k)``."""

    def __init__(self, dim: int, max_size: int = 20000):
        self.dim = dim
        self.max_size = max_size
        self.points = np.zeros((0, dim))

    def __len__(self) -> int:
        return self.points.shape[0]

    def add(self, points: np.ndarray) -> None:
        """Append (k, dim) points (or one (dim,) point)."""
        points = np.atleast_2d(np.asarray(points, dtype=np.float64))
        if points.shape[1] != self.dim:
            raise ValueError(f"points have {points.shape[1]} coordinates, D holds {self.dim}")
        self.points = np.concatenate([self.points, points])[-self.max_size :]

    def add_neighbourhood(
        self,
        rng: np.random.Generator,
        x: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
        count: int,
        radius: float,
    ) -> None:
        """Add ``x`` and ``count`` uniform points of its neighbourhood (clipped to ``[lower, upper]``)."""
        half = radius * (upper - lower) / 2.0
        pts = rng.uniform(x - half, x + half, size=(count, self.dim))
        self.add(np.concatenate([np.asarray(x)[None, :], np.clip(pts, lower, upper)]))

    def sample(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """``min(count, len)`` points drawn with replacement: (k, dim)."""
        if len(self) == 0:
            return np.zeros((0, self.dim))
        return self.points[rng.integers(0, len(self), size=count)]

    def state(self) -> np.ndarray:
        return self.points.copy()

    def load(self, points: np.ndarray) -> None:
        self.points = np.asarray(points, dtype=np.float64).reshape(-1, self.dim)
