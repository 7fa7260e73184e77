"""The string-stability ceiling of a separable certificate and each vehicle's start allowance (issue 23).

numpy only (compiled networks are read, nothing is solved).

**The ceiling.**  With predecessor following, vehicle i's error ``z = x_i`` (spacing error [m], speed
error [m/s]) moves as ``z' = A z + B (u(y) - u(z))``, ``A = [[1, dt], [0, 1]]``, ``B = (0, dt)``.  For a
linear controller ``u(z) = K z`` (clamp inactive on the follower's box) this is ``z' = F z + B v`` with
``F = A - B K`` and the predecessor's control ``v = K y``.  The transfer ``v -> w = K z`` has the Markov
parameters ``t_k = K F^k B`` (DC gain ``K (I - F)^-1 B = 1``).  For positively homogeneous ``W >= 0``,
``h >= 0``, the pair condition of ``verifier.strategies.compositional.milps`` with rate ``1 - eps2 = 1 / mu``,
``W(z') - (1 - eps2) W(z) <= h(y) - q h(z)``, summed along the trajectory from ``z = 0`` driven by one
impulse ``v`` with weights ``mu^k``, gives

    q <= q* = 1 / (mu * sum_{k>=0} mu^k |t_k|).

The weights of a separable certificate decay at best like ``c_{i+1} / c_i <= q*``, so vehicle 1's level
is at most ``q*^(N-1)`` times vehicle N's.

**The allowance.**  With the others at rest, vehicle i may start anywhere in ``{z : c_i W(z) <= rho}``
(``rho`` the certified level of V).  The largest box ``s * [-d, d]`` (``d``: the half-widths of vehicle i's
box, in m and m/s) inside it has ``s = (rho / c_i) / max_{[-d, d]} W`` for a bias-free W (positively
homogeneous), capped at 1 (the certified region is the box).
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import product

import numpy as np

from verifier.compiled.problem import CompiledNetwork
from verifier.compiled.separable_problem import SeparableProblem

ROUNDING = 1e-12
"""Relative widening of float64 evaluations (a few hundred ulps): maxima rounded up, allowances down."""


def loop_matrices(k: tuple[float, float] | np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(A (2, 2), B (2,), F = A - B K (2, 2))`` for ``u = K z``, ``K = (k_p [1/s^2], k_v [1/s])``, dt in s."""
    K = np.asarray(k, dtype=np.float64).reshape(2)
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([0.0, dt])
    return A, B, A - np.outer(B, K)


def rate(eps2: float) -> float:
    """``mu = 1 / (1 - eps2)``: the pair condition's rate ``1 - eps2`` is ``1 / mu`` (``0 <= eps2 < 1``)."""
    if not 0.0 <= eps2 < 1.0:
        raise ValueError(f"eps2 must be in [0, 1), got {eps2}")
    return 1.0 / (1.0 - eps2)


def markov_parameters(k: tuple[float, float] | np.ndarray, dt: float, terms: int) -> np.ndarray:
    """``t_k = K F^k B`` for ``k < terms`` (terms,): the impulse response of ``v -> K z`` (dimensionless)."""
    K = np.asarray(k, dtype=np.float64).reshape(2)
    _, B, F = loop_matrices(K, dt)
    out = np.empty(terms)
    x = B.copy()
    for j in range(terms):
        out[j] = K @ x
        x = F @ x
    return out


@dataclass(frozen=True)
class ImpulseSum:
    """``sum_{k>=0} mu^k |t_k|`` as ``partial`` (the first ``terms`` summed in float64) plus a remainder
    in ``[0, tail_bound]``; ``converges`` False when ``mu F`` has spectral radius >= 1 (the sum is then
    infinite unless the impulse response vanishes, and ``partial`` is meaningless)."""

    partial: float
    tail_bound: float
    terms: int
    converges: bool

    @property
    def value(self) -> float:
        """The sum to within ``tail_bound`` (the midpoint of the enclosure)."""
        return self.partial + 0.5 * self.tail_bound if self.converges else float("inf")


CHUNK = 65_536
"""The most terms of an orbit computed at once (``_orbit``): 1 MB of float64 per chunk."""


def _orbit(G: np.ndarray, x: np.ndarray, n: int) -> np.ndarray:
    """``G^j x`` for ``j < n``, shape (n, d), by doubling (``log2 n`` matrix products; each row within a
    few ulps of the step-by-step recurrence)."""
    X = np.empty((n, x.shape[0]))
    X[0] = x
    filled, P = 1, G
    while filled < n:
        m = min(filled, n - filled)
        X[filled:filled + m] = X[:m] @ P.T
        filled += m
        P = P @ P
    return X


def _power_norm_sum(G: np.ndarray, max_power: int) -> float | None:
    """An upper bound on ``sum_{j>=0} ||G^j||_inf`` (None when ``||G^P||_inf < 1/2`` for no ``P <= max_power``)."""
    P = np.eye(G.shape[0])
    partial = 0.0
    for _ in range(max_power):
        partial += float(np.abs(P).sum(axis=1).max())
        P = P @ G
        g = float(np.abs(P).sum(axis=1).max())
        if g < 0.5:
            return partial / (1.0 - g)
    return None


def impulse_sum(k: tuple[float, float] | np.ndarray, dt: float, eps2: float, rel_tol: float = 1e-14,
                max_terms: int = 1_000_000) -> ImpulseSum:
    """``sum_k mu^k |K F^k B|`` with a rigorous remainder: for ``k >= M``, ``mu^k |t_k| <= |K|_1
    ||G^(k-M)||_inf ||G^M B||_inf`` with ``G = mu F``, and ``sum_j ||G^j||_inf <= sum_{j<P} ||G^j||_inf /
    (1 - ||G^P||_inf)`` for the first P with ``||G^P||_inf < 1/2``.  Terms are added until the remainder
    bound is below ``rel_tol`` times the partial sum.  The orbit is computed in chunks of up to ``CHUNK``
    terms (``_orbit``) and summed in order (a loop over half a million 2-vectors took 7 s; a slowly
    decaying loop near the ceiling needs that many terms)."""
    mu = rate(eps2)
    K = np.asarray(k, dtype=np.float64).reshape(2)
    _, B, F = loop_matrices(K, dt)
    G = mu * F
    if float(np.max(np.abs(np.linalg.eigvals(G)))) >= 1.0:
        return ImpulseSum(float("inf"), float("inf"), 0, False)
    geo = _power_norm_sum(G, max_terms)
    if geo is None:
        return ImpulseSum(float("inf"), float("inf"), 0, False)
    k_norm = float(np.abs(K).sum())
    tiny = np.finfo(float).tiny
    partial, x, m, size = 0.0, B.copy(), 0, 64
    while m < max_terms:
        X = _orbit(G, x, min(size, max_terms - m))
        terms = np.abs(X @ K)
        tails = k_norm * np.abs(X).max(axis=1) * geo
        before = np.cumsum(np.concatenate([[partial], terms]))  # the partial sum before term j, then after all
        done = tails <= rel_tol * np.maximum(before[:-1], tiny)
        if done.any():
            j = int(np.argmax(done))
            return ImpulseSum(float(before[j]), float(tails[j]), m + j, True)
        partial, x, m, size = float(before[-1]), G @ X[-1], m + X.shape[0], min(2 * size, CHUNK)
    return ImpulseSum(partial, k_norm * float(np.abs(x).max()) * geo, max_terms, True)


def q_star(k: tuple[float, float] | np.ndarray, dt: float, eps2: float) -> float:
    """The ceiling ``q* = 1 / (mu sum_k mu^k |K F^k B|)`` (module doc; ``mu = 1 / (1 - eps2)``) of the
    followers' decay for the linear loop ``u = K z``, for any positively homogeneous W, h; 0 when the sum
    diverges (``mu F`` not stable: no positive decay is possible at that eps2)."""
    s = impulse_sum(k, dt, eps2)
    return 1.0 / (rate(eps2) * s.value) if s.converges else 0.0


# -- W's maximum on a box and the start allowance ---------------------------------------------------------

def _forward(net: CompiledNetwork, Z: np.ndarray) -> np.ndarray:
    """``net`` at the rows of ``Z`` (n, in) -> (n,) (a scalar network)."""
    slope = net.negative_slope
    x = Z
    layers = net.layers
    for j, (Wt, b) in enumerate(layers):
        x = x @ Wt.T + b
        if j < len(layers) - 1:
            x = np.maximum(x, slope * x)
    return x[:, 0]


def is_convex(net: CompiledNetwork) -> bool:
    """True when ``net`` is convex by structure: every layer after the first has non-negative weights (the
    leaky ReLU, slope in [0, 1), is convex and non-decreasing, so each layer keeps convexity; an
    input-convex network).  A sum of ``|linear|`` terms (``||T z||_1`` in the one- or two-hidden-layer form
    of ``verifier.model.known_cases`` / ``trainer.model.linear_init``) is one."""
    return all(bool(np.all(Wt >= 0.0)) for Wt, _ in net.layers[1:])


def _interval_max(net: CompiledNetwork, lo: np.ndarray, hi: np.ndarray) -> float:
    """An upper bound on ``max net`` over the box ``[lo, hi]`` by interval arithmetic (sound, loose)."""
    slope = net.negative_slope
    a, b = lo.astype(np.float64), hi.astype(np.float64)
    layers = net.layers
    for j, (Wt, bias) in enumerate(layers):
        pos, neg = np.maximum(Wt, 0.0), np.minimum(Wt, 0.0)
        a, b = pos @ a + neg @ b + bias, pos @ b + neg @ a + bias
        if j < len(layers) - 1:
            a, b = np.maximum(a, slope * a), np.maximum(b, slope * b)
    return float(b[0])


def max_on_box(net: CompiledNetwork, half_widths: np.ndarray) -> float:
    """An upper bound on ``max net(z)`` over ``|z_j| <= half_widths[j]`` (n,), in net's units.

    A convex net (``is_convex``) attains its maximum over a box at a vertex (a convex function on a
    polytope is maximised at an extreme point), so it is the largest of the ``2^n`` vertex values,
    rounded up by ``ROUNDING``; otherwise the interval bound (sound, possibly loose)."""
    d = np.asarray(half_widths, dtype=np.float64)
    if is_convex(net):
        V = np.array(list(product(*[(-w, w) for w in d])))
        m = float(_forward(net, V).max())
        return m + ROUNDING * abs(m)
    return _interval_max(net, -d, d)


@dataclass(frozen=True)
class Allowance:
    """Vehicle i's start allowance: the box ``|spacing error| <= metres`` [m], ``|speed error| <= mps`` [m/s]
    (``scale`` times its certified box's half-widths, ``0 <= scale <= 1``) lies in ``{c_i W <= rho}``."""

    scale: float
    metres: float
    mps: float


def start_allowances(rho: float, weights: np.ndarray, w: CompiledNetwork, half_widths: np.ndarray) -> list[Allowance]:
    """Per vehicle (``weights`` c (N,), ``half_widths`` (N, 2) of each vehicle's box in m and m/s), the
    largest box ``s_i * [-d_i, d_i]`` inside ``{z : c_i W(z) <= rho}`` (others at rest): for a bias-free W,
    ``W(s z) = s W(z)`` (s >= 0), so ``s_i = min(1, (rho / c_i) / max_{[-d_i, d_i]} W)`` with the maximum
    from ``max_on_box`` (exact at the vertices for a convex W, else an interval bound: ``s_i`` is then a
    sound under-estimate), rounded down by ``ROUNDING``.  ``rho <= 0`` gives zero allowances."""
    c = np.asarray(weights, dtype=np.float64)
    d = np.asarray(half_widths, dtype=np.float64).reshape(c.shape[0], 2)
    if w.has_bias:
        raise ValueError("the allowance needs a bias-free W (positively homogeneous)")
    cache: dict[bytes, float] = {}
    out = []
    for ci, di in zip(c, d, strict=True):
        key = di.tobytes()
        if key not in cache:
            cache[key] = max_on_box(w, di)
        wmax = cache[key]
        s = 0.0 if rho <= 0.0 or wmax <= 0.0 else min(1.0, (rho / ci) / wmax * (1.0 - ROUNDING))
        out.append(Allowance(s, s * float(di[0]), s * float(di[1])))
    return out


def linear_gain(controller: CompiledNetwork, half_widths: np.ndarray, rel_tol: float = 1e-9) -> np.ndarray | None:
    """``K`` (2,) when the controller is ``u = K z`` on the box ``|z| <= half_widths`` (2,) with its clamp
    inactive there, else None.  Exact for a one-layer bias-free net; a deeper one is taken as linear when
    it matches ``K z`` at the box's vertices and 64 seeded points to ``rel_tol`` (a check for the report's
    ceiling figure, not a proof)."""
    if controller.has_bias or controller.layers[-1][0].shape[0] != 1:
        return None
    d = np.asarray(half_widths, dtype=np.float64)
    if len(controller.layers) == 1:
        K = controller.layers[0][0][0]
    else:
        K = _forward(controller, np.diag(d)) / d
        pts = np.vstack([np.array(list(product(*[(-w, w) for w in d]))),
                         np.random.default_rng(0).uniform(-d, d, size=(64, 2))])
        err = np.abs(_forward(controller, pts) - pts @ K)
        if float(err.max()) > rel_tol * float(np.abs(K) @ d):
            return None
    clamp = controller.clamp
    peak = float(np.abs(K) @ d)
    if clamp is not None and not (peak <= clamp.upper[0] and -peak >= clamp.lower[0]):
        return None
    return np.asarray(K, dtype=np.float64)


@dataclass(frozen=True)
class CeilingFigures:
    """What the separable report adds (issue 23): ``q_star`` (None unless the controller is linear with its
    clamp inactive on the followers' box, the premise of the ceiling), and per vehicle the start allowance
    in m (``allowance_m``) and m/s (``allowance_mps``)."""

    q_star: float | None
    allowance_m: list[float]
    allowance_mps: list[float]


def ceiling_figures(problem: SeparableProblem, rho: float) -> CeilingFigures:
    """``q_star`` of the problem's controller on the followers' box (vehicle 2's, or vehicle 1's for
    N = 1) and ``start_allowances`` at ``rho`` for a separable problem on a box region around 0."""
    N = problem.vehicles
    half = np.minimum(-problem.lower, problem.upper).reshape(N, 2)  # the largest centred box in each vehicle's box
    follower = half[1] if N > 1 else half[0]
    K = linear_gain(problem.controller, follower)
    qs = None if K is None else q_star(K, problem.dt, problem.eps2)
    allow = start_allowances(rho, problem.weights, problem.W, half)
    return CeilingFigures(qs, [a.metres for a in allow], [a.mps for a in allow])
