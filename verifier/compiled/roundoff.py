"""When a float64 value is a violation: the rounding error of evaluating a claim's violation at a point.

A solver point is re-evaluated in float64 (``Problem.violation``).  Where the true value is 0 (say
``K y = 0`` exactly), the computed one may be ``+2.6e-19``: round-off, not a counterexample.  The standard
error bound of a dot product (Higham, *Accuracy and Stability of Numerical Algorithms*, eq. 3.5) is
``|fl(w . x) - w . x| <= gamma_n |w| . |x|`` with ``gamma_n = n u / (1 - n u)``, ``u = 2^-53``; through a
network it compounds layer by layer, and every term of a layer is at most what the same network computes
with ``|W|``, ``|b|`` on ``|x|`` (``abs_forward``; a leaky ReLU and a clamp never increase a magnitude).
So the computed violation is within ``gamma_D * M(x)`` of the exact one, with ``D`` the total length of the
chains of dot products (``depth``) and ``M(x)`` the sum of the absolute-value evaluations of every term
(``magnitude``).  ``margin`` is ``SAFETY`` times that bound: a point is a counterexample only where its
float64 violation exceeds ``margin`` (``is_violation``).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from verifier.compiled.problem import CompiledNetwork, Problem
from verifier.options import Condition

UNIT_ROUNDOFF = 2.0 ** -53
SAFETY = 8.0


def abs_forward(net: CompiledNetwork, X: np.ndarray) -> np.ndarray:
    """``|W_L| (... (|W_1| |X| + |b_1|) ...) + |b_L|``, clamped to the clamp's largest magnitude: an upper
    bound on the magnitude of every term of ``net(X)``: shape (batch, out)."""
    Y = np.abs(np.atleast_2d(np.asarray(X, dtype=np.float64)))
    for W, b in net.layers:
        Y = Y @ np.abs(W).T + np.abs(b)
    if net.clamp is not None:
        Y = np.minimum(Y, np.maximum(np.abs(net.clamp.lower), np.abs(net.clamp.upper)))
    return Y


class Evaluated(Protocol):
    """What ``margin`` (and the claim stage's region rule) needs of a compiled certificate (``Problem`` or
    ``SeparableProblem``): the region's bounds, shape (n,), too."""

    lower: np.ndarray
    upper: np.ndarray

    def magnitude(self, condition: Condition, X: np.ndarray) -> np.ndarray: ...

    @property
    def depth(self) -> int: ...


def problem_magnitude(problem: Problem, condition: Condition, X: np.ndarray) -> np.ndarray:
    """``magnitude`` for a monolithic ``Problem``: shape (batch,)."""
    X = np.atleast_2d(np.asarray(X, dtype=np.float64))
    absV = abs_forward(problem.lyapunov, X)[:, 0]
    if condition == "positivity":
        return problem.eps1 * np.abs(X).sum(axis=1) + absV
    absU = np.concatenate([abs_forward(problem.controller, np.abs(X[:, idx])) for idx in problem.inputs], axis=1)
    nxt = np.abs(X) @ np.abs(problem.A).T + absU @ np.abs(problem.B).T
    return abs_forward(problem.lyapunov, nxt)[:, 0] + absV


def problem_depth(problem: Problem) -> int:
    """``depth`` for a monolithic ``Problem``."""
    fan = sum(W.shape[1] + 1 for W, _ in problem.lyapunov.layers)
    return fan + sum(W.shape[1] + 1 for W, _ in problem.controller.layers) + problem.state_dim + 8


def margin(problem: Problem | Evaluated, condition: Condition, X: np.ndarray) -> np.ndarray:
    """``SAFETY * gamma_D * magnitude``: a float64 violation at most this is round-off: shape (batch,)."""
    if isinstance(problem, Problem):
        mag, depth = problem_magnitude(problem, condition, X), problem_depth(problem)
    else:
        mag, depth = problem.magnitude(condition, X), problem.depth
    nu = depth * UNIT_ROUNDOFF
    return SAFETY * nu / (1.0 - nu) * mag


def is_violation(problem: Problem | Evaluated, condition: Condition, x: np.ndarray, value: float) -> bool:
    """Whether ``value`` (the float64 violation at ``x``, shape (n,)) exceeds its rounding error."""
    return bool(value > float(margin(problem, condition, x)[0]))
