"""Template polygons for one vehicle's loop (issue 30): the polygon math of ``trainer.robust_product``.

One follower's error ``z = (e_p [m], e_v [m/s])`` under the controller pi (a 2-input network, its clamp where
declared) and its predecessor's command ``w`` [m/s^2] (the leader's ``a_0`` for vehicle 1) moves as

    z' = A z + B (w - pi(z)),   A = [[1, dt], [0, 1]],   B = (0, dt)          (paper eq. 5, one block).

A template polygon ``P(b) = {z : c_j . z <= b_j, j = 1..m}`` with fixed directions ``c_j`` (``directions``)
is robustly invariant for ``w in [w_lo, w_hi]`` iff ``h(b) <= b`` with

    h(b)_j = max_{z in P(b)} c_j . (A z - B pi(z)) + max(w_lo c_j . B, w_hi c_j . B)     (``support``).

pi is piecewise affine (leaky ReLU layers, then the clamp), so the function maximised is affine on each cell
of P(b)'s split by pi's pieces, and the maximum is at a vertex of a cell: ``arrangement_points`` splits P(b)
layer by layer by every neuron's zero line (affine on a cell already split by the earlier layers), then by
the clamp's two lines, and returns every cell's vertices.  The maximum is exact up to float64 round-off;
no sampling.  ``fixed_point`` iterates ``b <- max(floor, h(b) / lam)`` (``lam < 1`` leaves every facet a
relative margin ``1 - lam``) with Aitken steps along the slow mode.

A positively homogeneous controller (no biases) with its clamp inactive gives scaled copies: ``h`` for
``|w| <= r`` at ``r b`` is ``r h(b)`` for ``|w| <= 1``, so one unit polygon serves every vehicle
(``trainer.robust_product``'s chain ``P_i = r_i P_unit``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from verifier.compiled.problem import CompiledNetwork

log = logging.getLogger(__name__)

BIG = 1e3
"""Half-width of the square every polygon is clipped from, in P's scale (P(b) is bounded by its directions)."""


def directions(m: int, half_widths: tuple[float, float]) -> np.ndarray:
    """``m`` directions ``c_j = (cos t_j / b_p, sin t_j / b_v)``, ``t_j = 2 pi j / m`` (m, 2): uniform angles
    in coordinates scaled by the box's half-widths ``(b_p [m], b_v [m/s])``; m a multiple of 4 includes the
    box's own four faces (``c . z <= 1`` is then the face ``|z| <= b`` of the unit offset)."""
    if m < 4 or m % 4:
        raise ValueError(f"facets must be a multiple of 4, at least 4, got {m}")
    t = 2.0 * np.pi * np.arange(m) / m
    cs = np.round(np.stack([np.cos(t), np.sin(t)], axis=1), 15)
    return cs / np.asarray(half_widths, dtype=np.float64)[None, :]


def clip(V: np.ndarray, a: np.ndarray, beta: float) -> np.ndarray:
    """The convex polygon ``V`` (k, 2), vertices in order, intersected with ``a . z <= beta``."""
    if len(V) == 0:
        return V
    s = V @ a - beta
    out: list[np.ndarray] = []
    k = len(V)
    for i in range(k):
        p, q, sp, sq = V[i], V[(i + 1) % k], s[i], s[(i + 1) % k]
        if sp <= 0.0:
            out.append(p)
        if (sp < 0.0 < sq) or (sq < 0.0 < sp):
            out.append(p + (sp / (sp - sq)) * (q - p))
    return np.array(out).reshape(-1, 2)


def polygon(C: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The vertices (k, 2), counter-clockwise, of ``{z : C z <= b}``, clipped from a square of half-width
    ``BIG`` times P's own scale ``max |b| / min |c_j|`` (so a polygon of any size keeps its precision)."""
    scale = float(np.max(np.abs(b))) / float(np.min(np.hypot(C[:, 0], C[:, 1])))
    V = BIG * max(scale, 1e-300) * np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    for c, beta in zip(C, b, strict=True):
        V = clip(V, c, float(beta))
    return V


def _split(V: np.ndarray, s: np.ndarray) -> list[np.ndarray]:
    """A convex polygon ``V`` split where the affine function with values ``s`` at its vertices changes sign."""
    if np.all(s >= 0.0) or np.all(s <= 0.0):
        return [V]
    neg: list[np.ndarray] = []
    pos: list[np.ndarray] = []
    k = len(V)
    for i in range(k):
        p, q, sp, sq = V[i], V[(i + 1) % k], s[i], s[(i + 1) % k]
        if sp <= 0.0:
            neg.append(p)
        if sp >= 0.0:
            pos.append(p)
        if (sp < 0.0 < sq) or (sq < 0.0 < sp):
            x = p + (sp / (sp - sq)) * (q - p)
            neg.append(x)
            pos.append(x)
    return [np.array(neg), np.array(pos)]


def _pre_activations(net: CompiledNetwork, X: np.ndarray, layer: int) -> np.ndarray:
    """Layer ``layer``'s pre-activations at the points X (k, 2): shape (k, width)."""
    Y = X
    for idx, (W, b) in enumerate(net.layers):
        Z = Y @ W.T + b
        if idx == layer:
            return Z
        Y = np.maximum(Z, net.negative_slope * Z)
    raise IndexError(layer)


def arrangement_points(net: CompiledNetwork, V: np.ndarray, clamp: bool = True) -> np.ndarray:
    """Every vertex (k, 2) of the polygon ``V`` split into the cells on which ``pi`` is affine (each hidden
    neuron's zero line, then the clamp's lines ``raw = upper`` and ``raw = lower`` where ``clamp``)."""
    cells = [V]
    last = len(net.layers) - 1
    for layer in range(last):
        for n in range(net.layers[layer][0].shape[0]):
            cells = [part for cell in cells
                     for part in _split(cell, _pre_activations(net, cell, layer)[:, n])]
    if clamp and net.clamp is not None:
        for bound in (float(net.clamp.lower[0]), float(net.clamp.upper[0])):
            cells = [part for cell in cells
                     for part in _split(cell, _pre_activations(net, cell, last)[:, 0] - bound)]
    return np.vstack(cells)


@dataclass(frozen=True)
class VehicleLoop:
    """One vehicle's loop ``z' = A z + B (w - pi(z))``: the controller, the step dt [s] and whether the
    controller's clamp is applied (``False``: the raw network, for the homogeneous unit design)."""

    net: CompiledNetwork
    dt: float
    clamp: bool = True

    @property
    def A(self) -> np.ndarray:
        return np.array([[1.0, self.dt], [0.0, 1.0]])

    @property
    def B(self) -> np.ndarray:
        return np.array([0.0, self.dt])

    def pi(self, Z: np.ndarray) -> np.ndarray:
        """The command [m/s^2] at the points Z (k, 2): shape (k,)."""
        return (self.net(Z) if self.clamp else self.net.raw(Z))[:, 0]

    def step(self, Z: np.ndarray, w: np.ndarray | float) -> np.ndarray:
        """``A z + B (w - pi(z))`` for the points Z (k, 2)."""
        return Z @ self.A.T + np.outer(np.asarray(w, dtype=np.float64) - self.pi(Z), self.B)

    def points(self, C: np.ndarray, b: np.ndarray) -> np.ndarray:
        """The cell vertices of ``P(b)`` (where every maximum of an affine-on-cells function lies)."""
        return arrangement_points(self.net, polygon(C, b), self.clamp)

    def support(self, C: np.ndarray, b: np.ndarray, w_lo: float, w_hi: float) -> np.ndarray:
        """``h(b)`` of the module doc (m,): the largest ``c_j . z'`` over ``z in P(b)``, ``w in [w_lo, w_hi]``."""
        Z = self.points(C, b)
        if len(Z) == 0:
            raise ValueError("the polygon is empty (an offset is not positive)")
        Y = Z @ self.A.T - np.outer(self.pi(Z), self.B)
        cB = C @ self.B
        return (C @ Y.T).max(axis=1) + np.maximum(w_lo * cB, w_hi * cB)

    def command_range(self, C: np.ndarray, b: np.ndarray) -> tuple[float, float]:
        """``[min, max]`` of pi over ``P(b)`` [m/s^2] (exact: at the cell vertices)."""
        Z = self.points(C, b)
        if len(Z) == 0:
            raise ValueError("the polygon is empty (an offset is not positive)")
        u = self.pi(Z)
        return float(u.min()), float(u.max())


def fixed_point(loop: VehicleLoop, C: np.ndarray, w_lo: float, w_hi: float, floor: np.ndarray | None = None,
                lam: float = 1.0 - 1e-5, tol: float = 1e-10, max_iter: int = 20000) -> np.ndarray:
    """Offsets b (m,) with ``h(b) <= lam b`` where b exceeds ``floor`` (``b = max(floor, h(b) / lam)`` to
    ``tol``, relative): the least such polygon from ``b = floor`` (or the disturbance's own offsets).

    Plain iteration converges at the rate of the loop's slow mode (0.997 for k = (0.3, 10)), so every 8th
    step, where the ratio of successive steps has settled to ``rho < 1``, an Aitken step adds the geometric
    tail ``d rho / (1 - rho)``.  Raises ``ValueError`` where the offsets grow without bound (no invariant
    polygon: the loop is not contractive on these directions)."""
    cB = np.abs(C @ loop.B) * max(abs(w_lo), abs(w_hi))
    scale = float(np.max(cB)) if np.max(cB) > 0 else 1.0
    lo = np.zeros(len(C)) if floor is None else np.asarray(floor, dtype=np.float64)
    b = np.maximum(lo, cB + 1e-3 * scale)
    prev_d: np.ndarray | None = None
    rhos: list[float] = []
    for it in range(max_iter):
        new = np.maximum(lo, loop.support(C, b, w_lo, w_hi) / lam)
        d = new - b
        size = float(np.max(np.abs(d)))
        if size <= tol * float(np.max(np.abs(new))):
            log.debug("fixed point after %d steps", it)
            return new
        if not np.all(np.isfinite(new)) or np.max(new) > 1e6 * max(scale, float(np.max(lo))):
            raise ValueError("no invariant polygon: the offsets grow without bound")
        if prev_d is not None:
            prev = float(np.max(np.abs(prev_d)))
            rhos.append(size / prev if prev > 0 else 0.0)
        b, prev_d = new, d
        if len(rhos) >= 3 and it % 8 == 7:
            r0, r1, r2 = rhos[-3:]
            if 0.0 < r2 < 1.0 and abs(r2 - r1) < 1e-3 and abs(r1 - r0) < 1e-3:
                b = b + d * (r2 / (1.0 - r2))
                prev_d = None
                rhos.clear()
    raise ValueError(f"no fixed point after {max_iter} steps")
