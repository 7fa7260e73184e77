"""Points of a box and sampled (falsifying, never proving) checks of a certificate in float64.

A sampled violation is a real counterexample (re-evaluated by ``verifier.compiled.problem``); a sampled check that
finds none proves nothing and only decides whether a MILP call is worth its time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from verifier.compiled.problem import Problem
from verifier.model.certificate import Certificate

SAMPLE_SEED = 100003
"""The sampled checks of episode k draw from ``default_rng(seed * SAMPLE_SEED + k)`` (not the training RNG)."""


def uniform(rng: np.random.Generator, lower: np.ndarray, upper: np.ndarray, count: int) -> np.ndarray:
    """``count`` uniform points of the box: (count, n)."""
    return rng.uniform(lower, upper, size=(count, lower.shape[0]))


def on_faces(rng: np.random.Generator, lower: np.ndarray, upper: np.ndarray, count: int) -> np.ndarray:
    """``count`` uniform points of the box's boundary (a random face each): (count, n)."""
    X = uniform(rng, lower, upper, count)
    n = lower.shape[0]
    axis = rng.integers(0, n, size=count)
    side = rng.integers(0, 2, size=count).astype(bool)
    X[np.arange(count), axis] = np.where(side, upper[axis], lower[axis])
    return X


def vertices_sample(rng: np.random.Generator, lower: np.ndarray, upper: np.ndarray, count: int) -> np.ndarray:
    """``count`` random vertices of the box: (count, n)."""
    pick = rng.integers(0, 2, size=(count, lower.shape[0])).astype(bool)
    return np.where(pick, upper, lower)


@dataclass(frozen=True)
class SampledCheck:
    """Worst sampled violations and their points (float64, ``Problem``)."""

    positivity: float
    decrease: float
    positivity_point: np.ndarray
    decrease_point: np.ndarray

    @property
    def violated(self) -> bool:
        return self.positivity > 0 or self.decrease > 0


def sampled_check(cert: Certificate, count: int, seed: int) -> SampledCheck:
    """Evaluate both conditions on ``count`` points (half interior, half faces, plus some vertices)."""
    rng = np.random.default_rng(seed)
    lo, hi = cert.region.arrays()
    X = np.concatenate(
        [
            uniform(rng, lo, hi, count // 2),
            on_faces(rng, lo, hi, count // 2),
            vertices_sample(rng, lo, hi, 64),
        ]
    )
    problem = Problem.from_certificate(cert)
    pos = problem.positivity_violation(X)
    dec = problem.decrease_violation(X)
    ip, idec = int(np.argmax(pos)), int(np.argmax(dec))
    return SampledCheck(float(pos[ip]), float(dec[idec]), X[ip], X[idec])
