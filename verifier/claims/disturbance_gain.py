"""The physics ceiling of the robust claim (issue 30): the worst-case gain from the leader's acceleration to
every vehicle's spacing error under the controller's linearisation.

numpy only (the controller is read, nothing is solved).  A figure of the physics, not a proof.

**The gain.**  Linearise the controller at the origin, ``u(z) ~ K z`` (``K = (k_p [1/s^2], k_v [1/s])``:
exact where ``verifier.claims.string_ceiling.linear_gain`` finds the controller linear with its clamp inactive on
vehicle 1's box, else central differences at 1e-6 of the box).  The linearised platoon is the cascade

    x_1(k+1) = F x_1 + B a_0(k),   x_i(k+1) = F x_i + B K x_(i-1),   F = A - B K,

so vehicle i's spacing error is ``e_p,i(k) = sum_j h_i(k - j) a_0(j)`` with ``h_i`` the impulse response
from a_0 to e_p,i.  Over ``|a_0(k)| <= a_max`` the largest ``|e_p,i(k)|`` any leader reaches from the
origin is ``a_max G_i``, ``G_i = sum_k |h_i(k)|`` [m / (m/s^2)] (the l1 norm of h_i; attained at step T by
the bang-bang leader ``a_0(j) = a_max sign(h_i(T - j))``, for T large).  With constant spacing and
predecessor following G_i grows with i (string instability: ``G_1 = 1 / k_p`` for a loop whose impulse
response does not change sign, ``G_100 = 2.18`` for ``k = (1.2, 8)``, dt = 0.1 s).

**The ceiling.**  The largest a_max for which the linearised loop started at the origin keeps every spacing
error within its box: ``min_i b_i / G_i``, ``b_i = min(-lower_i1, upper_i1)`` [m].  No certificate can
prove a larger leader bound for a set that contains the origin (the linear loop is the controller where
the clamp is inactive; a clamp only makes the loop weaker).

``G_i`` is summed until the remaining state is below ``1e-12`` of the partial sums (the loop's modes
decay geometrically; ``gains`` raises ``ValueError`` where F is not Schur stable).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from verifier.claims.string_ceiling import loop_matrices
from verifier.compiled.problem import CompiledNetwork

if TYPE_CHECKING:
    from verifier.results import LeaderCeiling

log = logging.getLogger(__name__)

REL_TAIL = 1e-12
"""Stop summing when the state's largest |entry| times the loop's gain bound is below this times the sums."""
MAX_STEPS = 200_000
"""The most steps summed (a loop that needs more is reported as not converged)."""


def impulse_responses(k: tuple[float, float] | np.ndarray, dt: float, vehicles: int, steps: int) -> np.ndarray:
    """``h_i(t)`` for t < ``steps``: shape (steps, vehicles), the spacing errors after a unit leader impulse
    ``a_0(0) = 1`` [m/s^2] in the linearised cascade (module doc)."""
    K = np.asarray(k, dtype=np.float64).reshape(2)
    A, B, _ = loop_matrices(K, dt)
    X = np.zeros((vehicles, 2))
    out = np.empty((steps, vehicles))
    lead = 1.0
    for t in range(steps):
        u = X @ K
        prev = np.concatenate([[lead], u[:-1]])
        lead = 0.0
        X = X @ A.T + np.outer(prev - u, B)
        out[t] = X[:, 0]
    return out


@dataclass(frozen=True)
class LeaderGains:
    """``gains`` G_i [m per m/s^2] (N,), the gain ``K`` used and whether it is exact (the controller linear on
    vehicle 1's box) or a linearisation; ``steps`` summed."""

    gains: np.ndarray
    K: np.ndarray
    exact: bool
    steps: int


def gains(k: tuple[float, float] | np.ndarray, dt: float, vehicles: int) -> tuple[np.ndarray, int]:
    """``(G, steps)``: ``G_i = sum_t |h_i(t)|`` (shape (vehicles,)) and the steps summed (module doc)."""
    K = np.asarray(k, dtype=np.float64).reshape(2)
    A, B, F = loop_matrices(K, dt)
    if not float(np.max(np.abs(np.linalg.eigvals(F)))) < 1.0:
        raise ValueError(f"the linearised loop u = {K[0]:g} e_p + {K[1]:g} e_v is not stable at dt = {dt:g} s: "
                         "no finite gain from the leader")
    X = np.zeros((vehicles, 2))
    G = np.zeros(vehicles)
    lead = 1.0
    room = 1.0 - _radius(F)
    for t in range(MAX_STEPS):
        u = X @ K
        prev = np.concatenate([[lead], u[:-1]])
        lead = 0.0
        X = X @ A.T + np.outer(prev - u, B)
        G += np.abs(X[:, 0])
        if t > 10 and float(np.abs(X).max()) * vehicles < REL_TAIL * float(G.min()) * room:
            return G, t + 1
    raise ValueError(f"the gain from the leader did not converge in {MAX_STEPS} steps")


def _radius(F: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(F))))


def linearisation(controller: CompiledNetwork, half_widths: np.ndarray) -> tuple[np.ndarray, bool]:
    """``(K, exact)``: the controller's gain on a box ``|z| <= half_widths`` (2,), exact where it is linear
    there (``verifier.claims.string_ceiling.linear_gain``), else central differences at the origin (step 1e-6 of
    the box)."""
    from verifier.claims.string_ceiling import linear_gain

    d = np.asarray(half_widths, dtype=np.float64)
    K = linear_gain(controller, d)
    if K is not None:
        return K, True
    step = 1e-6 * d
    P = np.diag(step)
    K = (controller(P)[:, 0] - controller(-P)[:, 0]) / (2.0 * step)
    return np.asarray(K, dtype=np.float64), False


def leader_gains(controller: CompiledNetwork, dt: float, lower: np.ndarray, upper: np.ndarray) -> LeaderGains:
    """``LeaderGains`` of a platoon's controller on its region (``lower``, ``upper``: shape (2N,))."""
    N = lower.shape[0] // 2
    half = np.minimum(-lower, upper)[:2]
    K, exact = linearisation(controller, half)
    G, steps = gains(K, dt, N)
    return LeaderGains(G, K, exact, steps)


def ceiling(G: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
    """``min_i b_i / G_i`` [m/s^2] with ``b_i = min(-lower_i1, upper_i1)`` (module doc)."""
    b = np.minimum(-lower[0::2], upper[0::2])
    return float(np.min(b / G))


def worst_leader(h: np.ndarray, a_max: float) -> np.ndarray:
    """The bang-bang leader ``a_0(j) = a_max sign(h(T - 1 - j))``, j < T = len(h): it drives the spacing error
    whose impulse response is ``h`` (shape (T,), ``h[t]`` the response t + 1 steps after the impulse) to
    ``a_max sum_t |h(t)|`` at step T."""
    return a_max * np.sign(h[::-1])


def leader_ceiling(controller: CompiledNetwork, dt: float, lower: np.ndarray, upper: np.ndarray, a_max: float,
                   certified: bool) -> LeaderCeiling | None:
    """The report's ``LeaderCeiling`` beside the declared ``a_max`` [m/s^2] (``certified``: the report
    verified it); None where the linearised loop has no finite gain (logged)."""
    from verifier.results import LeaderCeiling

    try:
        g = leader_gains(controller, dt, lower, upper)
    except ValueError as exc:
        log.warning("no physics ceiling: %s", exc)
        return None
    top = ceiling(g.gains, lower, upper)
    G = g.gains
    how = "" if g.exact else (", the controller's linearisation at 0: it is not this linear law on vehicle 1's box, "
                              "or its clamp is active there")
    gain = (f"the worst-case gain from a_0 to the spacing error G_1 = {G[0]:.4g} m per m/s^2" if G.shape[0] == 1 else
            f"the worst-case gain from a_0 to the spacing error grows with N: vehicle 1 {G[0]:.4g}, vehicle "
            f"{G.shape[0]} {G[-1]:.4g} m per m/s^2")
    words = (f"{'certified' if certified else 'declared (not certified)'} a_max {a_max:g} m/s^2; physics ceiling of "
             f"the linearised loop {top:.4g} m/s^2 (u = {g.K[0]:.4g} e_p + {g.K[1]:.4g} e_v{how}; {gain})")
    return LeaderCeiling(gain_k=[float(v) for v in g.K], exact=g.exact, spacing_gain=[float(v) for v in G],
                         ceiling_accel_max=top, statement=words)
