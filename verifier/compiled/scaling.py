"""Units: every certificate is verified in units where its box and its V are of size about 1 (issue 15).

Both claims are homogeneous in V: multiplying V and eps1 by ``s > 0`` changes neither, it multiplies both
violations by ``s``.  For bias-free networks and a scaled clamp, scaling the state by ``c > 0`` is a
symmetry too.  The solver's tolerances are absolute, so the verifier first changes units, exactly:

    x = c y,   V(x) = s V_n(y),   u(x) = c u_n(y)     (c, s powers of two)

The normalised problem (``verifier.compiled.problem.Problem``, the compiled certificate) has the region ``region /
c``; V's first-layer weights times ``c`` and its last layer (weights and bias) divided by ``s``; the
controller's first-layer weights times ``c``, its last layer and clamp divided by ``c``; ``eps1 c / s``; the
same ``eps2``, ``A``, ``B`` (the platoon's ``dt``). Every hidden neuron is rescaled too (its row and bias
times a power of two r, its column in the next layer divided by r: ``sigma(r z) = r sigma(z)``), so that its
pre-activation on the box is about 1 as well; otherwise a network whose hidden units are tiny keeps them
tiny. Then ``y+ = A y + B u_n(y)`` is the same closed loop and both violations are ``s`` times the
normalised ones. Multiplying a float by a power of two is exact (barring overflow and subnormals, which
``normalise`` checks by a round trip), and so is every float64 forward pass of the normalised networks, so
the normalised problem is *the same* problem in other units, not an approximation of it.

``c`` is the power of two nearest the box's largest |bound|, ``s`` the power of two nearest V's scale
on the box: the largest of ``|V(x)|`` and ``eps1 ||x||_1`` over a fixed set of points (the box's corners
along each axis, its centre and 512 seeded uniform samples).  The tolerance of ``verified`` is then
relative: ``tolerance * s`` in V's units.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass

import numpy as np

from verifier.compiled.problem import CompiledNetwork, Problem
from verifier.encoding.operators import Clamp

SCALE_SAMPLES = 512

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Units:
    """``x = x_scale * y`` (state, and the controller's output), ``V = v_scale * V_n``; powers of two."""

    x_scale: float = 1.0
    v_scale: float = 1.0

    @property
    def identity(self) -> bool:
        return self.x_scale == 1.0 and self.v_scale == 1.0


def power_of_two(value: float) -> float:
    """The power of two nearest ``value`` (in log scale); 1 for 0, inf or NaN."""
    if not math.isfinite(value) or value <= 0.0:
        return 1.0
    return math.ldexp(1.0, round(math.log2(value)))


def scale_points(problem: Problem) -> np.ndarray:
    """Points of the region at which V's scale is measured: shape ``(2n + 1 + SCALE_SAMPLES, n)``."""
    lower, upper = problem.lower, problem.upper
    n = lower.shape[0]
    centre = np.clip(np.zeros(n), lower, upper)
    axis = np.repeat(centre[None, :], 2 * n, axis=0)
    axis[np.arange(n), np.arange(n)] = upper
    axis[n + np.arange(n), np.arange(n)] = lower
    rng = np.random.default_rng(0)
    return np.vstack([axis, centre[None, :], rng.uniform(lower, upper, size=(SCALE_SAMPLES, n))])


def choose_units(problem: Problem) -> Units:
    """The units ``normalise`` uses: box and V of size about 1 (see the module doc)."""
    x_scale = power_of_two(float(np.max(np.maximum(np.abs(problem.lower), np.abs(problem.upper)))))
    X = scale_points(problem)
    v = float(np.max(np.abs(problem.V(X))))
    v = max(v, float(problem.eps1 * np.abs(X).sum(axis=1).max()))
    return Units(x_scale, power_of_two(v))


def _rescaled(net: CompiledNetwork, in_scale: float | np.ndarray, out_scale: float, Y: np.ndarray) -> CompiledNetwork:
    """``net`` for inputs ``y = x / in_scale`` (a scalar, or one power of two per input, shape ``(in,)``)
    and outputs divided by ``out_scale``, every hidden neuron
    rescaled by a power of two so that its pre-activation on the points ``Y`` (shape ``(b, in)``) is at
    most about 1: row i of layer k and its bias times ``r_i``, column i of layer k+1 divided by it
    (``sigma(r z) = r sigma(z)`` for r > 0).  The clamp is divided by ``out_scale`` too.  Raises
    ``ValueError`` if a weight does not map back exactly."""
    layers = net.layers
    slope = net.negative_slope
    prev = np.ones(layers[0][0].shape[1]) / np.asarray(in_scale, dtype=np.float64)  # r_{-1}: y = x r_{-1}
    out = []
    for k, (W, b) in enumerate(layers):
        if k == len(layers) - 1:
            r = np.full(W.shape[0], 1.0 / out_scale)
        else:
            z = Y @ (W / prev[None, :]).T + b
            r = np.array([1.0 / power_of_two(float(m)) if m > 0 else 1.0 for m in np.abs(z).max(axis=0)])
        Wn, bn = W * r[:, None] / prev[None, :], b * r
        if not (np.array_equal(Wn / r[:, None] * prev[None, :], W) and np.array_equal(bn / r, b)):
            raise ValueError(f"the units x = {np.max(in_scale):g} y are not exact for this network")
        if k < len(layers) - 1:
            zn = Y @ Wn.T + bn
            Y = np.maximum(zn, slope * zn)
        out.append((Wn, bn))
        prev = r
    clamp = None
    if net.clamp is not None:
        clamp = Clamp(net.clamp.lower / out_scale, net.clamp.upper / out_scale)
        if not (np.array_equal(clamp.lower * out_scale, net.clamp.lower)
                and np.array_equal(clamp.upper * out_scale, net.clamp.upper)):
            raise ValueError(f"the units u = {out_scale:g} u_n are not exact for the clamp")
    return dataclasses.replace(net, layers=tuple(out), clamp=clamp)


def normalise(problem: Problem, units: Units) -> Problem:
    """The same problem in the units ``units`` (module doc); ``problem`` itself where they are the identity.

    Raises ``ValueError`` if a weight would overflow or lose bits (the caller then keeps the units)."""
    if units.identity:
        return problem
    c, s = units.x_scale, units.v_scale
    Y = scale_points(problem) / c  # points of the normalised box
    lyap = _rescaled(problem.lyapunov, c, s, Y)
    ctrl = _rescaled(problem.controller, c, c, np.vstack([Y[:, idx] for idx in problem.inputs]))
    lower, upper, eps1 = problem.lower / c, problem.upper / c, problem.eps1 * c / s
    level = None if problem.level is None else problem.level / s  # the sublevel claim's rho scales with V
    ultimate = None if problem.ultimate is None else (problem.ultimate[0] / s, problem.ultimate[1])  # level like V
    if not (np.array_equal(lower * c, problem.lower) and np.array_equal(upper * c, problem.upper)
            and eps1 * s / c == problem.eps1 and (level is None or level * s == problem.level)
            and (ultimate is None or ultimate[0] * s == problem.ultimate[0])):  # type: ignore[index]
        raise ValueError(f"the units x = {c:g} y, V = {s:g} V_n are not exact for the region, eps1, rho or the "
                         "ultimate level")
    disturbance = None if problem.disturbance is None else problem.disturbance.scaled(c)  # d enters like x
    return dataclasses.replace(problem, lyapunov=lyap, controller=ctrl, lower=lower, upper=upper, eps1=eps1,
                               level=level, disturbance=disturbance, ultimate=ultimate)


def normalised(problem: Problem) -> tuple[Units, Problem]:
    """``choose_units(problem)`` and the problem in them, or the identity units and ``problem`` itself
    where those are not exact (a warning is logged)."""
    units = choose_units(problem)
    try:
        return units, normalise(problem, units)
    except ValueError as exc:
        log.warning("%s: verifying in the certificate's own units", exc)
        return Units(), problem
