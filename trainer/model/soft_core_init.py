"""Closed-form starting weights for a *soft-core* law: ``u = z - (1 - r) clip(z, -D, D)``, ``z = k^T x``.

Inside the core ``|z| <= D`` [m/s^2] the law acts with ``r`` times the slope of the linear law ``k``
(the sensing noise, which lives there, passes through softened); outside it acts with the full slope,
shifted by ``(1 - r) D`` towards zero.  ``r = 1`` is the linear law, ``r = 0`` a hard dead zone (a band
of equilibria that no Lyapunov function certifies); ``0 < r < 1`` keeps a linear core of slope ``r k``
around the origin, which the compositional proofs need (``trainer.perf_separable``).

The network is the trainer's two-hidden-layer leaky-ReLU ``ControllerNet`` (slope a, width h >= 8):

* layer 1: ``sigma(z), sigma(-z), sigma(z + D), sigma(z - D)`` (and zero rows);
* layer 2: ``sigma(+-s_j)`` for each of those four signals (``s = (sigma(s) - sigma(-s)) / (1 + a)``);
* output: ``z = (s_1 - s_2) / (1 + a)`` and ``clip(z, -D, D) = (s_3 - s_4 - 2 a D) / (1 - a) - D``
  (``relu(w) = (sigma(w) - a w) / (1 - a)``).

A *ridge core* (``ridge_core_layers``) softens the law along another direction w: ``u = k^T x - C clip(w^T x,
-D, D)``; its small-signal gains ``k - C w`` and its large-signal ones ``k`` then differ in direction, not only in
size (the soft core is the ridge core with ``w = k``, ``C = 1 - r``; BENCHMARKS.md, "A non-separable family").
The same network with layer-1 rows 3 and 4 along w.

numpy only; ``tests/trainer/test_soft_core_init.py`` checks both against the closed form.
"""

from __future__ import annotations

import numpy as np


def soft_core(z: np.ndarray, dead: float, core_slope: float) -> np.ndarray:
    """The law's shape ``z - (1 - r) clip(z, -D, D)`` [m/s^2] of ``z`` (any shape)."""
    return z - (1.0 - core_slope) * np.clip(z, -dead, dead)


def ridge_core(x: np.ndarray, k: tuple[float, float], ridge: tuple[float, float], dead: float, weight: float
               ) -> np.ndarray:
    """The ridge core's shape ``k^T x - C clip(w^T x, -D, D)`` [m/s^2] (unclamped) at states x (..., 2)."""
    x = np.asarray(x, dtype=np.float64)
    return x @ np.asarray(k, dtype=np.float64) - weight * np.clip(x @ np.asarray(ridge, dtype=np.float64), -dead, dead)


def soft_core_layers(k: tuple[float, float], dead: float, core_slope: float, hidden: int,
                     slope: float) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Weights ``[W1 (h, 2), W2 (h, h), W3 (1, h)]`` and biases with ``net(x) = soft_core(k^T x, D, r)`` exactly
    (``net(0) = 0``).  Raises ``ValueError`` for ``hidden < 8``, ``D <= 0``, ``r`` outside ``(0, 1]`` or a
    leaky slope outside ``[0, 1)``."""
    if not 0.0 < core_slope <= 1.0:
        raise ValueError(f"the core's slope ratio r must be in (0, 1], got {core_slope}")
    return _core_layers(k, k, dead, 1.0 - core_slope, hidden, slope)


def ridge_core_layers(k: tuple[float, float], ridge: tuple[float, float], dead: float, weight: float, hidden: int,
                      slope: float) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """``soft_core_layers`` for the ridge core ``net(x) = k^T x - C clip(w^T x, -D, D)`` (module doc).  Raises
    ``ValueError`` also for ``C < 0`` or small-signal gains ``k - C w`` that are not both positive: a core without
    position (or velocity) feedback holds a band of states that no Lyapunov function certifies."""
    if not weight >= 0.0:
        raise ValueError(f"the ridge's weight C must be >= 0, got {weight}")
    small = np.asarray(k, dtype=np.float64) - weight * np.asarray(ridge, dtype=np.float64)
    if not np.all(small > 0.0):
        raise ValueError(f"the ridge core's small-signal gains k - C w = ({small[0]:.6g}, {small[1]:.6g}) must both "
                         "be positive (position and velocity feedback at the origin)")
    return _core_layers(k, ridge, dead, weight, hidden, slope)


def _core_layers(k: tuple[float, float], ridge: tuple[float, float], dead: float, c: float, hidden: int,
                 slope: float) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The network of the module doc for ``k^T x - c clip(w^T x, -D, D)``, ``w = ridge``."""
    if hidden < 8:
        raise ValueError(f"the soft-core controller needs at least 8 neurons per hidden layer, got {hidden}")
    if not dead > 0.0:
        raise ValueError(f"the core's half-width D must be positive [m/s^2], got {dead}")
    if not 0.0 <= slope < 1.0:
        raise ValueError(f"the leaky slope must be in [0, 1), got {slope}")
    a = slope
    kk, w = np.asarray(k, dtype=np.float64), np.asarray(ridge, dtype=np.float64)
    W1, b1 = np.zeros((hidden, 2)), np.zeros(hidden)
    W1[0], W1[1], W1[2], W1[3] = kk, -kk, w, w
    b1[2], b1[3] = dead, -dead
    W2, b2 = np.zeros((hidden, hidden)), np.zeros(hidden)
    for j in range(4):
        W2[2 * j, j], W2[2 * j + 1, j] = 1.0, -1.0
    signal = np.zeros(4)  # the output's weight on each recovered layer-1 signal s_j
    signal[0], signal[1] = 1.0 / (1.0 + a), -1.0 / (1.0 + a)
    signal[2], signal[3] = -c / (1.0 - a), c / (1.0 - a)
    W3 = np.zeros((1, hidden))
    for j in range(4):
        W3[0, 2 * j], W3[0, 2 * j + 1] = signal[j] / (1.0 + a), -signal[j] / (1.0 + a)
    b3 = np.array([c * 2.0 * a * dead / (1.0 - a) + c * dead])
    return [W1, W2, W3], [b1, b2, b3]
