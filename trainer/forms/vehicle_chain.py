"""The chain of per-vehicle polygons of a product set (issue 30), built on ``trainer.forms.vehicle_polytopes``.

Vehicle 1's command input is the leader's ``a_0 in [-a_max, a_max]``; vehicle i >= 2's is its predecessor's
command ``pi(z_(i-1))``, ``z_(i-1) in P_(i-1)``, so its range ``U_(i-1) = [min, max]`` of pi over P_(i-1) (exact,
at the cell vertices) is the next loop's disturbance.  Two ways to build ``P_1 .. P_N`` on shared directions C:

* ``per_vehicle`` (any controller, the clamp included): ``P_i`` = the least polygon with ``h_i(b) <= lam b``
  for ``w`` in ``U_(i-1)`` widened by ``delta`` (``a_max (1 + delta)`` for vehicle 1), above the floor
  ``b_ij >= s max_{z in s box_i} c_j . z / s`` (so P_i contains the start box ``s * box_i``);
* ``scaled`` (a positively homogeneous controller, the clamp inactive on every P_i): ``P_i = r_i P_unit``,
  ``P_unit`` invariant for ``|w| <= 1``, ``U = max |pi|`` over ``P_unit``,

      r_1 = max(a_max (1 + delta), sigma_1),   r_i = max(U r_(i-1) (1 + delta), sigma_i),

  ``sigma_i`` the least r with ``s * box_i`` inside ``r P_unit``.

A chain fits where every ``P_i`` lies inside vehicle i's box shrunk by ``margin`` (relative) and, where a
smallest spacing error ``g - d`` [m] is given, above it by the same margin; ``start_scale`` is then the
largest s with ``s * box_i`` inside every ``P_i``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from trainer.forms.vehicle_polytopes import VehicleLoop, fixed_point, polygon

MODES = ("per_vehicle", "scaled")
TINY = 1e-6
"""The smallest a_max [m/s^2] or start scale a search tries where the other is 0 (both 0: P = {0})."""


@dataclass(frozen=True)
class ChainSpec:
    """What a chain must satisfy: the leader bound ``a_max`` [m/s^2], the start scale s, the vehicles' box
    half-widths (N, 2) [m, m/s], the smallest allowed spacing error [m] (None: the box's), and the margins."""

    a_max: float
    start_scale: float
    half_widths: np.ndarray
    spacing_floor: float | None = None
    delta: float = 1e-4
    margin: float = 1e-3
    lam: float = 1.0 - 1e-5


@dataclass
class Chain:
    """A built chain: offsets (N, m) (rows up to the first vehicle that does not fit), the command range of
    each P_i (N, 2) [m/s^2], its spacing-error range (N, 2) [m], each vehicle's start scale, and why it does
    not fit (None where it does)."""

    offsets: np.ndarray
    command_ranges: np.ndarray
    spacing_ranges: np.ndarray
    start_scales: np.ndarray
    failure: str | None = None
    notes: list[str] = field(default_factory=list)
    spec: ChainSpec | None = None

    @property
    def fits(self) -> bool:
        return self.failure is None

    @property
    def start_scale(self) -> float:
        return float(self.start_scales.min()) if len(self.start_scales) else 0.0


def box_support(C: np.ndarray, half_widths: np.ndarray) -> np.ndarray:
    """``max_{|z| <= half_widths} c_j . z`` (m,) for one vehicle's box."""
    return np.abs(C) @ np.asarray(half_widths, dtype=np.float64)


def _fit_failure(V: np.ndarray, hw: np.ndarray, spec: ChainSpec, i: int) -> str | None:
    """Why the polygon V (k, 2) of vehicle i (1-based) is not inside its shrunk box (None: it is)."""
    ext = np.abs(V).max(axis=0)
    limit = hw * (1.0 - spec.margin)
    if np.any(ext > limit):
        return (f"P_{i} reaches |e_p| {ext[0]:.4g} m, |e_v| {ext[1]:.4g} m/s: outside vehicle {i}'s box "
                f"({hw[0]:g} m, {hw[1]:g} m/s)")
    if spec.spacing_floor is not None and V[:, 0].min() < spec.spacing_floor * (1.0 - spec.margin):
        return f"P_{i} reaches a spacing error {V[:, 0].min():.4g} m below the minimum gap's {spec.spacing_floor:g} m"
    return None


def _record(chain_rows: list[tuple[np.ndarray, tuple[float, float], np.ndarray, float]], failure: str | None,
            notes: list[str] | None = None) -> Chain:
    if not chain_rows:
        empty = np.zeros((0, 2))
        return Chain(np.zeros((0, 0)), empty, empty, np.zeros(0), failure, notes or [])
    b, u, sp, s = zip(*chain_rows, strict=True)
    return Chain(np.array(b), np.array(u), np.array(sp), np.array(s), failure, notes or [])


def start_scale_of(C: np.ndarray, b: np.ndarray, hw: np.ndarray) -> float:
    """The largest s with ``s * box`` inside ``P(b)`` (P(b) contains the origin: b > 0)."""
    return float(np.min(b / box_support(C, hw)))


def build_per_vehicle(loop: VehicleLoop, C: np.ndarray, spec: ChainSpec) -> Chain:
    """The ``per_vehicle`` chain of the module doc (stops at the first vehicle that does not fit)."""
    rows = []
    w_lo, w_hi = -spec.a_max * (1.0 + spec.delta), spec.a_max * (1.0 + spec.delta)
    for i, hw in enumerate(spec.half_widths, start=1):
        floor = spec.start_scale * box_support(C, hw)
        try:
            b = fixed_point(loop, C, w_lo, w_hi, floor=floor, lam=spec.lam)
        except ValueError as exc:
            return _record(rows, f"vehicle {i}: {exc}")
        V = polygon(C, b)
        u = loop.command_range(C, b)
        rows.append((b, u, np.array([V[:, 0].min(), V[:, 0].max()]), start_scale_of(C, b, hw)))
        failure = _fit_failure(V, hw, spec, i)
        if failure is not None:
            return _record(rows, failure)
        width = spec.delta * max(abs(u[0]), abs(u[1]))
        w_lo, w_hi = u[0] - width, u[1] + width
    return _record(rows, None)


def unit_polygon(loop: VehicleLoop, C: np.ndarray, lam: float = 1.0 - 1e-5) -> np.ndarray:
    """``P_unit``'s offsets (m,): invariant for ``|w| <= 1`` under the raw (unclamped) controller."""
    raw = VehicleLoop(loop.net, loop.dt, clamp=False)
    return fixed_point(raw, C, -1.0, 1.0, lam=lam)


def build_scaled(loop: VehicleLoop, C: np.ndarray, spec: ChainSpec, unit: np.ndarray | None = None) -> Chain:
    """The ``scaled`` chain of the module doc; ``unit``: ``unit_polygon``'s offsets where already computed."""
    if loop.net.has_bias:
        raise ValueError("the scaled chain needs a positively homogeneous controller (no biases)")
    unit = unit_polygon(loop, C, spec.lam) if unit is None else unit
    raw = VehicleLoop(loop.net, loop.dt, clamp=False)
    V1 = polygon(C, unit)
    lo1, hi1 = raw.command_range(C, unit)
    gain = max(abs(lo1), abs(hi1))
    rows = []
    r = 0.0
    for i, hw in enumerate(spec.half_widths, start=1):
        sigma = spec.start_scale * float(np.max(box_support(C, hw) / unit))
        drive = spec.a_max if i == 1 else gain * r
        r = max(drive * (1.0 + spec.delta), sigma)
        b = r * unit
        V = r * V1
        rows.append((b, (r * lo1, r * hi1), np.array([V[:, 0].min(), V[:, 0].max()]), start_scale_of(C, b, hw)))
        clamp = loop.net.clamp
        if loop.clamp and clamp is not None and (r * hi1 > float(clamp.upper[0]) or r * lo1 < float(clamp.lower[0])):
            return _record(rows, f"P_{i}: the clamp is active (pi in [{r * lo1:.4g}, {r * hi1:.4g}] m/s^2): "
                                 "use the per_vehicle chain")
        failure = _fit_failure(V, hw, spec, i)
        if failure is not None:
            return _record(rows, failure)
    return _record(rows, None, [f"unit polygon: pi in [{lo1:.6g}, {hi1:.6g}] for |w| <= 1 (gain {gain:.6g})"])


def build(loop: VehicleLoop, C: np.ndarray, spec: ChainSpec, mode: str, unit: np.ndarray | None = None) -> Chain:
    """The chain of ``mode`` (one of ``MODES``)."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    chain = build_per_vehicle(loop, C, spec) if mode == "per_vehicle" else build_scaled(loop, C, spec, unit)
    return replace(chain, spec=spec)


def _bisect(fits: Any, lo: float, hi: float, rel: float) -> float:
    """The largest x in [lo, hi] with ``fits(x)`` (``fits(lo)`` true), to ``rel * hi``."""
    while hi - lo > rel * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if fits(mid) else (lo, mid)
    return lo


def largest_start_scale(loop: VehicleLoop, C: np.ndarray, spec: ChainSpec, mode: str, rel: float = 1e-3,
                        unit: np.ndarray | None = None) -> Chain:
    """The chain at the largest s in [0, 1] whose chain fits at ``spec.a_max``; raises ``ValueError`` where
    none fits even at s = 0."""
    def chain(s: float) -> Chain:
        return build(loop, C, replace(spec, start_scale=s), mode, unit)

    lo = 0.0 if spec.a_max > 0.0 else TINY  # a_max = s = 0: the point {0}, no polygon with offsets > 0
    zero = chain(lo)
    if not zero.fits:
        raise ValueError(f"no product set at a_max = {spec.a_max:g} m/s^2: {zero.failure}")
    if chain(1.0).fits:
        return chain(1.0)
    return chain(_bisect(lambda s: chain(s).fits, lo, 1.0, rel))


def largest_a_max(loop: VehicleLoop, C: np.ndarray, spec: ChainSpec, mode: str, rel: float = 1e-3,
                  unit: np.ndarray | None = None) -> Chain:
    """The chain at the largest a_max whose chain fits with ``spec.start_scale`` (a start scale reached);
    raises ``ValueError`` where none fits even at a_max = 0."""
    def chain(a: float) -> Chain:
        return build(loop, C, replace(spec, a_max=a), mode, unit)

    lo = 0.0 if spec.start_scale > 0.0 else TINY  # a_max = s = 0: the point {0}
    zero = chain(lo)
    if not zero.fits:
        raise ValueError(f"no product set with start scale {spec.start_scale:g}: {zero.failure}")
    hi = 1.0
    while chain(hi).fits:
        hi *= 2.0
        if hi > 1e4:
            raise ValueError("a_max grows without bound: the chain fits at every leader bound tried")
    return chain(_bisect(lambda a: chain(a).fits, lo, hi, rel))
