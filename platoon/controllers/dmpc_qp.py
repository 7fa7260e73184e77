"""The DMPC's condensed quadratic program, its data built for all vehicles at once, and its solver.

Vehicle i plans desired velocities ``w = (v_des(0), ..., v_des(H-1))`` [m/s] over a horizon of H steps
with its own model (eq. 1, delay tau_i).  Its predicted states ``S = Phi s0 + Gamma w`` (2H,) are
``(p(1), v(1), ..., p(H), v(H))``, and its accelerations ``a = (w - v(0..H-1)) / tau_i = Ma w + Na s0``
(eq. 3).  The cost (Zheng et al. 2017, with a soft terminal cost instead of the terminal equality) is

    sum_k ||S_k - r_pred_k||_F^2 + ||S_k - r_own_k||_G^2 + R a_{k-1}^2  +  ||S_H - r_pred_H||_QT^2,

``r_pred``: the predecessor's assumed trajectory offset by the headway, ``r_own``: the vehicle's own
previous plan; subject to ``speed_limits`` on w and ``accel_limits`` on a.  As a QP in w:
``min 0.5 w' Hq w + f' w``, ``Hq = 2 (Gamma' Q Gamma + R Ma' Ma)`` fixed per tau_i and
``f = f_s0 s0 + f_c c`` with ``c = Q r`` the weighted targets.  Positions are taken relative to the
vehicle's own position (the model is translation invariant), which keeps the data well scaled.

Solving: the unconstrained minimiser ``-Hq^{-1} f`` (an explicit linear law precomputed per vehicle) is
computed for every vehicle in one batched product;
where it satisfies all limits it is the QP's optimum (the QP is strictly convex), and only the others go to
DAQP, one dense QP each.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import daqp
import numpy as np

log = logging.getLogger(__name__)

FEAS_TOL = 1e-9
"""Slack [m/s, m/s^2] within which the unconstrained minimiser counts as satisfying the limits."""


@dataclass(frozen=True)
class DMPCWeights:
    """The DMPC's tuning: horizon H [steps] and diagonal weights on (position [1/m^2], velocity [s^2/m^2]).

    ``pred``: F, deviation from the predecessor's plan offset by d; ``own``: G, deviation from the own
    previous plan; ``effort``: R [s^4/m^2] on each acceleration; ``terminal``: QT, the soft terminal cost
    on the deviation from the predecessor's terminal state.
    """

    horizon: int = 50
    pred: tuple[float, float] = (10.0, 5.0)
    own: tuple[float, float] = (1.0, 1.0)
    effort: float = 1.0
    terminal: tuple[float, float] = (100.0, 50.0)

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise ValueError(f"horizon must be at least 1 step, got {self.horizon}")
        if min(*self.pred, *self.own, *self.terminal) < 0.0 or self.effort <= 0.0:
            raise ValueError("weights must be non-negative and the effort weight positive")


@dataclass(frozen=True)
class CondensedQP:
    """The condensed QP of every vehicle, stacked over vehicles n = 0..N-1 (see module doc).

    Shapes: ``Phi`` (N, 2H, 2), ``Gamma`` (N, 2H, H), ``Ma`` (N, H, H), ``Na`` (N, H, 2),
    ``hessian`` (N, H, H), ``f_s0`` (N, H, 2), ``f_c`` (N, H, 2H), ``q`` (2H,) the diagonal of Q, and
    the unconstrained minimiser's gains ``gain_s0 = -Hq^{-1} f_s0`` (N, H, 2), ``gain_c = -Hq^{-1} f_c``
    (N, H, 2H), so that ``w_free = gain_s0 s0 + gain_c c``.
    """

    tau: np.ndarray
    dt: float
    weights: DMPCWeights
    Phi: np.ndarray
    Gamma: np.ndarray
    Ma: np.ndarray
    Na: np.ndarray
    hessian: np.ndarray
    f_s0: np.ndarray
    f_c: np.ndarray
    q: np.ndarray
    gain_s0: np.ndarray
    gain_c: np.ndarray

    @property
    def horizon(self) -> int:
        return self.weights.horizon


def prediction_matrices(tau: np.ndarray, dt: float, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """``(Phi (N, 2H, 2), Gamma (N, 2H, H))`` with ``S = Phi s0 + Gamma w`` under eq. 1 for each tau_i."""
    tau = np.asarray(tau, dtype=np.float64)
    N, H = tau.size, horizon
    A = np.zeros((N, 2, 2))
    A[:, 0, 0], A[:, 0, 1], A[:, 1, 1] = 1.0, dt, 1.0 - dt / tau
    b = np.zeros((N, 2))
    b[:, 1] = dt / tau
    Phi = np.zeros((N, H, 2, 2))
    Ab = np.zeros((N, H, 2))  # Ab[:, j] = A^j b
    Ak = np.broadcast_to(np.eye(2), (N, 2, 2)).copy()
    for j in range(H):
        Ab[:, j] = np.einsum("nij,nj->ni", Ak, b)
        Ak = A @ Ak
        Phi[:, j] = Ak
    Gamma = np.zeros((N, H, 2, H))
    for k in range(H):  # S_{k+1} = A^{k+1} s0 + sum_{j<=k} A^{k-j} b w_j
        Gamma[:, k, :, : k + 1] = Ab[:, k::-1].transpose(0, 2, 1)
    return Phi.reshape(N, 2 * H, 2), Gamma.reshape(N, 2 * H, H)


def condense(tau: np.ndarray, dt: float, weights: DMPCWeights) -> CondensedQP:
    """Build the fixed part of every vehicle's QP (done once per fleet; ``tau`` (N,) [s], ``dt`` [s])."""
    tau = np.asarray(tau, dtype=np.float64)
    N, H = tau.size, weights.horizon
    Phi, Gamma = prediction_matrices(tau, dt, H)
    # velocities v(0..H-1) = Pv s0 + Gv w; a = (w - v) / tau
    Pv = np.zeros((N, H, 2))
    Pv[:, 0, 1] = 1.0
    Pv[:, 1:] = Phi[:, 1 : 2 * H - 1 : 2]
    Gv = np.zeros((N, H, H))
    Gv[:, 1:] = Gamma[:, 1 : 2 * H - 1 : 2]
    Ma = (np.eye(H) - Gv) / tau[:, None, None]
    Na = -Pv / tau[:, None, None]
    q = np.tile(np.add(weights.pred, weights.own), H)
    q[-2:] += weights.terminal
    R = weights.effort
    GtQ = Gamma.transpose(0, 2, 1) * q
    hessian = 2.0 * (GtQ @ Gamma + R * Ma.transpose(0, 2, 1) @ Ma)
    hessian = 0.5 * (hessian + hessian.transpose(0, 2, 1))
    f_s0 = 2.0 * (GtQ @ Phi + R * Ma.transpose(0, 2, 1) @ Na)
    f_c = -2.0 * Gamma.transpose(0, 2, 1)
    gain_s0 = -np.linalg.solve(hessian, f_s0)
    gain_c = -np.linalg.solve(hessian, f_c)
    return CondensedQP(tau=tau, dt=dt, weights=weights, Phi=Phi, Gamma=Gamma, Ma=Ma, Na=Na, hessian=hessian,
                       f_s0=f_s0, f_c=f_c, q=q, gain_s0=gain_s0, gain_c=gain_c)


def weighted_targets(weights: DMPCWeights, r_pred: np.ndarray, r_own: np.ndarray) -> np.ndarray:
    """``c = F r_pred + G r_own`` (+ ``QT r_pred`` at step H): shape (..., 2H) from (..., H, 2) targets."""
    c = r_pred * np.asarray(weights.pred) + r_own * np.asarray(weights.own)
    c[..., -1, :] += r_pred[..., -1, :] * np.asarray(weights.terminal)
    return c.reshape(*c.shape[:-2], -1)


@dataclass
class SolveStats:
    """Counters over a run: QPs posed, QPs that needed DAQP, DAQP failures, seconds inside DAQP."""

    qps: int = 0
    daqp_calls: int = 0
    failures: int = 0
    daqp_seconds: float = 0.0
    statuses: dict[str, int] = field(default_factory=dict)


DAQP_STATUS = {
    2: "soft_optimal",
    1: "optimal",
    -1: "infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration_limit",
    -5: "nonconvex",
    -6: "overdetermined_initial_set",
}
"""DAQP's exit flags (https://darnstrom.github.io/daqp/parameters); only 1 and 2 are accepted."""


def batched_matvec(M: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``y[..., n, :] = M[n] @ x[..., n, :]``: (N, a, b) times (..., N, b) -> (..., N, a).

    One matrix product per vehicle over all leading indices (trials) at once, which BLAS does much
    faster than ``einsum`` for these sizes.
    """
    lead = x.shape[:-2]
    N, b = x.shape[-2:]
    cols = np.moveaxis(x.reshape(-1, N, b), 0, -1)  # (N, b, T)
    y = np.matmul(M, cols)  # (N, a, T)
    return np.ascontiguousarray(np.moveaxis(y, -1, 0)).reshape(*lead, N, M.shape[1])


def solve_qps(
    qp: CondensedQP,
    s0: np.ndarray,
    c: np.ndarray,
    accel_limits: tuple[float, float],
    speed_limits: tuple[float, float],
    stats: SolveStats | None = None,
    screen: bool = True,
) -> np.ndarray:
    """Every vehicle's optimal plan ``w`` (..., N, H) [m/s] from ``s0`` (..., N, 2), ``c`` (..., N, 2H).

    ``s0`` is in relative coordinates (own position 0).  ``screen=False`` sends every QP to DAQP (for
    benchmarks and tests; the answer is the same).  A vehicle whose QP DAQP cannot solve (never seen
    with the default limits) keeps the clipped unconstrained plan, and ``stats.failures`` counts it.
    """
    w = batched_matvec(qp.gain_s0, s0) + batched_matvec(qp.gain_c, c)
    a_off = batched_matvec(qp.Na, s0)
    a = batched_matvec(qp.Ma, w) + a_off
    (a_lo, a_hi), (v_lo, v_hi) = accel_limits, speed_limits
    tol = FEAS_TOL
    bad = ((w < v_lo - tol) | (w > v_hi + tol) | (a < a_lo - tol) | (a > a_hi + tol)).any(axis=-1)
    if not screen:
        bad[...] = True
    stats = stats if stats is not None else SolveStats()
    stats.qps += int(np.prod(bad.shape))
    H = qp.horizon
    sense = np.zeros(2 * H, dtype=np.int32)
    bu_v, bl_v = np.full(H, float(v_hi)), np.full(H, float(v_lo))
    t0 = time.perf_counter()
    for idx in zip(*np.nonzero(bad), strict=True):
        n = idx[-1]
        bu = np.concatenate([bu_v, a_hi - a_off[idx]])
        bl = np.concatenate([bl_v, a_lo - a_off[idx]])
        f = qp.f_s0[n] @ s0[idx] + qp.f_c[n] @ c[idx]  # contiguous: DAQP misreads strided buffers
        x, _, flag, _ = daqp.solve(qp.hessian[n], f, qp.Ma[n], bu, bl, sense)
        status = DAQP_STATUS.get(flag, f"exitflag_{flag}")
        stats.statuses[status] = stats.statuses.get(status, 0) + 1
        if flag in (1, 2):
            w[idx] = x
        else:
            stats.failures += 1
            log.warning("DAQP returned %s for vehicle %d; using the clipped unconstrained plan",
                        status, n + 1)
            w[idx] = np.clip(w[idx], v_lo, v_hi)
    stats.daqp_calls += int(bad.sum())
    stats.daqp_seconds += time.perf_counter() - t0
    return w


def predicted_states(qp: CondensedQP, s0: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``S = Phi s0 + Gamma w`` as (..., N, H, 2) [m, m/s] (positions relative to s0's)."""
    S = batched_matvec(qp.Phi, s0) + batched_matvec(qp.Gamma, w)
    return S.reshape(*S.shape[:-1], qp.horizon, 2)
