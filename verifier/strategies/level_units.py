"""The units of the level-set and block-box plans: one power of two per block, so that a level set of V is
about 1 in every block (``verifier.strategies.level_set``, ``verifier.strategies.block_box``; derivation in
docs/verifier.md).

When V's values spread over many decades (vehicle blocks weighted ``q^(i-1)``), one scale for the whole
state leaves the far blocks' level set far below HiGHS's tolerances.  Here the state gets one scale per
group instead:

* ``scale_groups``: the groups sharing one scale (a controller copy's inputs, or a coordinate no copy reads);
* ``block_scales``: per group the power of two ``D_g`` nearest the group's extent in a box;
* ``level_points``: sampled points of a level set ``{V = level}``, from which the box is taken;
* ``scaled_loop``: the closed loop in the units ``x = D x'``: ``V'(x') = V(D x') / level``, copy c's
  controller ``pi(D_c z) / D_c`` (``verifier.compiled.scaling._rescaled``, its clamp divided by D_c), ``A' = D^-1 A
  D``, ``B' = D^-1 B diag(D_copy)``.  Every one of these is exact in binary floating point (powers of two;
  checked).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from verifier.compiled.problem import CompiledNetwork, Problem
from verifier.compiled.scaling import _rescaled, power_of_two

BOX_SAMPLES = 2048
"""Sampled points of ``{V = rho}`` (axis directions and seeded uniform directions in H)."""


def scale_groups(problem: Problem) -> list[np.ndarray]:
    """State indices sharing one scale: each controller copy's inputs (when the copies read disjoint
    coordinates), and each coordinate no copy reads on its own; one group of all coordinates otherwise."""
    n = problem.state_dim
    seen = np.zeros(n, dtype=int)
    for idx in problem.inputs:
        seen[idx] += 1
    if np.any(seen > 1):
        return [np.arange(n)]
    return [np.asarray(idx) for idx in problem.inputs] + [np.array([j]) for j in np.flatnonzero(seen == 0)]


def block_scales(groups: list[np.ndarray], extent: np.ndarray) -> np.ndarray:
    """Per coordinate, the power of two nearest the group's largest extent (shape ``(n,)``)."""
    D = np.ones(extent.shape[0])
    for g in groups:
        m = float(np.max(extent[g]))
        D[g] = power_of_two(m) if m > 0.0 else 1.0
    return D


def level_points(problem: Problem, lower: np.ndarray, upper: np.ndarray, level: float,
                 inside: bool = True) -> np.ndarray:
    """Points ``y = level d / V(d)`` of ``{V = level}`` for the axis directions of ``[lower, upper]`` and
    ``BOX_SAMPLES`` seeded uniform directions in it (``inside``: only those inside the box): shape ``(k, n)``."""
    n = lower.shape[0]
    axis = np.vstack([np.diag(upper), np.diag(lower)])
    rng = np.random.default_rng(0)
    d = np.vstack([axis, rng.uniform(lower, upper, size=(BOX_SAMPLES, n))])
    d = d[np.abs(d).sum(axis=1) > 0.0]
    v = problem.V(d)
    d, v = d[v > 0.0], v[v > 0.0]
    y = d * (level / v)[:, None]
    return y[np.all((y >= lower) & (y <= upper), axis=1)] if inside else y


@dataclass(frozen=True)
class ScaledLoop:
    """The closed loop in the units ``x = D x'``, ``V = level V'`` (all exact): ``lyapunov`` is V',
    ``controllers[c]`` copy c's ``pi(D_c z) / D_c``; ``A`` (n, n), ``B`` (n, m_total); ``lower``/``upper``
    (n,): the scaled box."""

    lyapunov: CompiledNetwork
    controllers: tuple[CompiledNetwork, ...]
    A: np.ndarray
    B: np.ndarray
    inputs: tuple[np.ndarray, ...]
    lower: np.ndarray
    upper: np.ndarray
    eps2: float
    D: np.ndarray
    level: float


def _exact_div(a: np.ndarray, b: np.ndarray, what: str) -> np.ndarray:
    out = a / b
    if not np.array_equal(out * b, a) or not np.all(np.isfinite(out)):
        raise ValueError(f"the level-set units are not exact for {what}")
    return out


def scaled_loop(problem: Problem, lower: np.ndarray, upper: np.ndarray, D: np.ndarray, level: float,
                samples: np.ndarray | None = None) -> ScaledLoop:
    """``problem`` on the box ``[lower, upper]`` in the units ``x = D x'``, ``V = level V'`` (module doc);
    every hidden neuron rescaled to about 1 on the scaled box's axis points and ``samples``
    (scaled points, shape ``(k, n)``).  Raises ``ValueError`` where a weight would not map back exactly."""
    lo, hi = _exact_div(lower, D, "the box"), _exact_div(upper, D, "the box")
    rng = np.random.default_rng(1)
    Y = np.vstack([np.diag(hi), np.diag(lo), rng.uniform(lo, hi, size=(512, lo.shape[0])),
                   *([] if samples is None else [samples])])
    V = _rescaled(problem.lyapunov, D, level, Y)
    d_copy = [float(D[idx][0]) for idx in problem.inputs]
    if any(not np.all(D[idx] == d) for d, idx in zip(d_copy, problem.inputs, strict=True)):
        raise ValueError("a controller copy's inputs need one scale")
    ctrls = tuple(_rescaled(problem.controller, d, d, Y[:, idx])
                  for d, idx in zip(d_copy, problem.inputs, strict=True))
    m = problem.controller.layers[-1][0].shape[0]
    Du = np.repeat(np.asarray(d_copy), m)
    A = _exact_div(problem.A * D[None, :], D[:, None], "A")
    B = _exact_div(problem.B * Du[None, :], D[:, None], "B")
    if not (np.array_equal(A * D[:, None] / D[None, :], problem.A)
            and np.array_equal(B * D[:, None] / Du[None, :], problem.B)):
        raise ValueError("the level-set units are not exact for A, B")
    return ScaledLoop(V, ctrls, A, B, problem.inputs, lo, hi, problem.eps2, D, level)


def describe_spread(scales: np.ndarray) -> str:
    """A block box's half-widths ``scales`` (shape ``(n,)``), unit-free: their number and the ratio of the
    largest to the smallest (the messages of both plans)."""
    distinct = sorted(set(scales.tolist()))
    if len(distinct) == 1:
        return "one half-width for every coordinate"
    return f"{len(distinct)} half-widths, the largest {distinct[-1] / distinct[0]:.3g} times the smallest"

