"""Units for the compositional proof: issue 15's rule (``verifier.compiled.scaling``) on every small MILP.

The solver's tolerances are absolute, so each pair, supply and positivity MILP is solved in units where
its box and its value are of size about 1, exactly (powers of two), and its bounds are mapped back:

    z = x_scale y,   W(z) = s W_n(y),   h(z) = s h_n(y),   pi(z) = x_scale pi_n(y)

with ``x_scale`` the power of two nearest the region's largest |bound| and ``s`` (per part) the power of
two nearest the part's scale on its boxes: the largest of ``|W|``, ``|h|`` (where the part uses them) and
(positivity) ``(eps1 / c) ||z||_1`` at fixed points (``verifier.compiled.scaling.scale_points``).  The part's value is
then
``s`` times its normalised value, so its proven bound is ``s`` times the normalised one.

The claim's tolerance is relative too: ``tolerance * v_scale`` in V's units, with ``v_scale`` the power of
two nearest V's scale ``max_i c_i |W|`` (and ``eps1 ||z||_1``) over every vehicle's box: from V alone.
Multiplying W, h and eps1 by one factor, or every c_i by one factor, therefore
changes neither a part's normalised problem nor its normalised tolerance (up to the power-of-two rounding),
so the verdicts are invariant to the units of W, h, c and eps1 together.

Everything here reads compiled networks and arrays (``verifier.compiled.separable_problem`` calls it while it
compiles a certificate), never the pydantic model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from verifier.compiled.problem import CompiledNetwork
from verifier.compiled.scaling import _rescaled, power_of_two, scale_points

Box = tuple[np.ndarray, np.ndarray]


@dataclass(frozen=True)
class PartUnits:
    """``z = x_scale y`` (state and the controller's output) and ``W, h = w_scale (W_n, h_n)``."""

    x_scale: float = 1.0
    w_scale: float = 1.0


class _BoxOnly:
    """What ``scale_points`` reads of a problem: ``lower`` and ``upper``."""

    def __init__(self, lower: np.ndarray | None = None, upper: np.ndarray | None = None) -> None:
        self.lower, self.upper = lower, upper


def box_points(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The fixed points of a box at which scales are measured: shape (k, dim)."""
    return scale_points(_BoxOnly(lo, hi))  # type: ignore[arg-type]


def function_scale(W: CompiledNetwork, h: CompiledNetwork, boxes: list[Box], positivity_scale: float = 0.0,
                   with_w: bool = True, with_h: bool = True) -> float:
    """The largest of ``|W|`` (``with_w``), ``|h|`` (``with_h``) and ``positivity_scale ||z||_1`` at the
    fixed points of ``boxes``: the scale a part is *solved* in (a part's *tolerance* never depends on h,
    ``verifier.strategies.compositional.proof``)."""
    scale = 0.0
    for lo, hi in boxes:
        Z = box_points(lo, hi)
        if with_w:
            scale = max(scale, float(np.abs(W(Z)[:, 0]).max()))
        if with_h:
            scale = max(scale, float(np.abs(h(Z)[:, 0]).max()))
        scale = max(scale, positivity_scale * float(np.abs(Z).sum(axis=1).max()))
    return scale


def units_of(x_scale: float, scale: float) -> PartUnits:
    """The units of a MILP whose box is about ``x_scale`` and whose value is about ``scale``."""
    return PartUnits(x_scale, power_of_two(scale))


def x_scale_of(lower: np.ndarray, upper: np.ndarray) -> float:
    """The power of two nearest the region's largest |bound|."""
    return power_of_two(float(np.max(np.maximum(np.abs(lower), np.abs(upper)))))


def v_scale_of(W: CompiledNetwork, weights: np.ndarray, eps1: float, boxes: list[tuple[Box, list[int]]]) -> float:
    """V's scale (a power of two) from V alone: the largest of ``c_i |W|`` and ``eps1 ||z||_1`` at the fixed
    points of every vehicle's box (``boxes``: each distinct box with its vehicles, 0-based); h plays no
    part (issue 19: a supply 1e9 times W made the tolerance 537 in V's units)."""
    scale = 0.0
    for box, idx in boxes:
        c_max = float(weights[idx].max())
        scale = max(scale, c_max * function_scale(W, W, [box], eps1 / c_max, with_h=False))
    return power_of_two(scale)


def normalised_networks(W: CompiledNetwork, h: CompiledNetwork, controller: CompiledNetwork, lower: np.ndarray,
                        upper: np.ndarray, eps1: float, units: PartUnits
                        ) -> tuple[CompiledNetwork, CompiledNetwork, CompiledNetwork, np.ndarray, np.ndarray, float]:
    """W, h, pi, the region and eps1 in ``units``: region / x_scale, W and h / w_scale (inputs y = z /
    x_scale), the controller ``pi_n(y) = pi(x_scale y) / x_scale`` and its clamp / x_scale, eps1 * x_scale
    / w_scale; every hidden neuron rescaled by a power of two (``verifier.compiled.scaling._rescaled``) on the fixed
    points of every vehicle's box.  Raises ``ValueError`` where a number does not map back exactly."""
    c, s = units.x_scale, units.w_scale
    Y = box_points(lower[:2] / c, upper[:2] / c)
    for i in range(1, lower.shape[0] // 2):
        Y = np.vstack([Y, box_points(lower[2 * i: 2 * i + 2] / c, upper[2 * i: 2 * i + 2] / c)])
    Wn, hn, pin = _rescaled(W, c, s, Y), _rescaled(h, c, s, Y), _rescaled(controller, c, c, Y)
    lo_n, hi_n, eps1_n = lower / c, upper / c, eps1 * c / s
    if not (np.array_equal(lo_n * c, lower) and np.array_equal(hi_n * c, upper) and eps1_n * s / c == eps1):
        raise ValueError(f"the units x = {c:g} y, W = {s:g} W_n are not exact for the region or eps1")
    return Wn, hn, pin, lo_n, hi_n, eps1_n
