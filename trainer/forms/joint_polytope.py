"""A coupled template polytope over the whole platoon state (issue 30): its directions, fixed point and search.

``P(b) = {x in R^2N : C x <= b}`` with fixed rows C (``template``) is robustly invariant for the leader's
``|a_0| <= a_max`` iff ``h(b) <= b`` (``trainer.forms.joint_oracle``: h is the clamped closed loop's support,
exact up to the solver).  h is monotone in b (P(b) grows with b), so from a floor ``b_0`` the iteration

    b_(k+1) = max(b_k, h(b_k) / lam)          (``grow``; lam < 1 leaves every facet a relative margin)

grows towards the least fixed point above ``b_0``; it stops where ``h(b) <= lam_accept b`` on every facet (an
invariant P, ``lam < lam_accept < 1``), or fails where P leaves the box shrunk by ``margin`` (relative).  The
floor ``b_0 = s |C| hw`` is the support of the start box ``s * box`` (hw: the box's half-widths), so P contains
it.  The slow mode of the loop (0.986 per step for perf_n1's linearisation) makes plain iteration slow, so a
round also takes the fixed point of h's tangent (``newton_step``, from the LP's multipliers) where that is
larger: policy iteration, exact in one step for a linear loop on a fixed active set.  ``largest_start_scale`` bisects s,
every trial starting from the last fitting design (a lower bound of the next one's fixed point).

**Directions** (``template``; x ordered as ``verifier.compiled.problem.Problem``: (e_p1, e_v1, e_p2, ...)):
the box's axes, and for the controller's linearisation ``u = K x_i`` (``verifier.claims.disturbance_gain.
linearisation``) with closed loop ``F = A + B (I_N kron K)`` the rows ``+-e_k^T F^t`` and ``+-k_i^T F^t`` (vehicle
i's command t steps ahead) for t in ``terms``, and F's real left eigenvectors; unit length, parallel rows
kept once.  The ``K F^t`` rows make the set's command range the loop's gain rather than its round-off (the
lesson of ``trainer.forms.vehicle_chain``'s product sets).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from trainer.forms.joint_oracle import JointLoop, OracleError, extents
from trainer.forms.vehicle_polytopes import directions
from verifier.claims.disturbance_gain import linearisation

log = logging.getLogger(__name__)

AITKEN_EVERY = 8
AITKEN_CAP = 200.0
"""The most multiples of the last step that an Aitken step adds; after an undone step (``grow``) the cap is a
quarter of the factor undone."""
NEWTON_CAP = 1.05
NEWTON_BELOW = 1.03
"""Newton steps only after a round whose worst ``h / b`` is below ``NEWTON_BELOW`` (near the fixed point, where
the tangent is a good model), their offsets capped at ``NEWTON_CAP`` times the plain step's."""
DEFAULT_TERMS = (0, 1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48)
"""The powers t of the ``K F^t`` and ``e_k F^t`` rows (``template``)."""


def closed_loop(K: np.ndarray, vehicles: int, dt: float, matrices: tuple[np.ndarray, np.ndarray, np.ndarray]
                ) -> tuple[np.ndarray, np.ndarray]:
    """``(F (2N, 2N), Kb (N, 2N))``: the linearised loop ``x' = F x`` under ``u = Kb x``, ``Kb = I_N kron K``."""
    A, B, _ = matrices
    Kb = np.kron(np.eye(vehicles), np.asarray(K, dtype=np.float64)[None, :])
    return A + B @ Kb, Kb


def template(loop: JointLoop, half_widths: np.ndarray, terms: tuple[int, ...] = DEFAULT_TERMS,
             eigen: bool = True, angles: int = 16) -> np.ndarray:
    """The rows C (m, 2N) of the module doc (unit length, in +- pairs, parallel duplicates dropped);
    ``half_widths`` (2N,): the box's; ``angles`` (a multiple of 4): uniform angles in every vehicle's own
    plane (e_p_i, e_v_i), in the box's scaled coordinates (``trainer.forms.vehicle_polytopes.directions``:
    the box's axes among them)."""
    n = 2 * loop.vehicles
    hw = np.asarray(half_widths, dtype=np.float64)
    K, _ = linearisation(loop.net, hw[:2])
    F, Kb = closed_loop(K, loop.vehicles, loop.dt, loop.matrices)
    rows = [np.eye(n)[k] / hw[k] for k in range(n)]
    for i in range(loop.vehicles):
        for c in directions(angles, (float(hw[2 * i]), float(hw[2 * i + 1]))):
            r = np.zeros(n)
            r[2 * i: 2 * i + 2] = c
            rows.append(r)
    for t in sorted(set(int(t) for t in terms)):
        Ft = np.linalg.matrix_power(F, t)
        if t > 0:
            rows += list(Ft)
        rows += list(Kb @ Ft)
    if eigen:
        values, vectors = np.linalg.eig(F.T)
        rows += [vectors[:, j].real for j in range(n) if abs(values[j].imag) < 1e-12]
    R = np.array([r for r in rows if np.linalg.norm(r) > 1e-12])
    R = R / np.linalg.norm(R, axis=1, keepdims=True)
    both = np.vstack([R, -R])
    keep: list[int] = []
    for j in range(len(both)):
        if not keep or np.min(np.linalg.norm(both[keep] - both[j], axis=1)) > 1e-6:
            keep.append(j)
    return both[keep]


@dataclass(frozen=True)
class GrowSpec:
    """The fixed point's settings: the iteration's ``lam``, the acceptance ``lam_accept``, the box ``margin``
    (relative), the most rounds, Newton (policy-iteration) steps on or off, ``far``: rounds after one whose
    worst ``h / b`` exceeds it solve no MILP (``grow``; inf: every round may), and ``boost``: a round with the
    MILP near the fixed point also takes ``boost - 1`` times the growth since the last such round (``grow``'s
    extrapolation; 1: none)."""

    lam: float = 1.0 - 2e-4
    lam_accept: float = 1.0 - 1e-4
    margin: float = 1e-3
    max_rounds: int = 600
    newton: bool = False
    far: float = np.inf
    boost: float = 1.0


@dataclass(frozen=True)
class Design:
    """A designed P: offsets b (m,), its extents ``lo``, ``hi`` (2N,), the largest s with ``s * box`` in P,
    the oracle rounds it took, and why it failed (None: invariant by the LP oracle and inside the box)."""

    b: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    start_scale: float
    rounds: int
    failure: str | None = None

    @property
    def fits(self) -> bool:
        return self.failure is None


def start_scale_of(C: np.ndarray, b: np.ndarray, half_widths: np.ndarray) -> float:
    """The largest s with ``s * box`` inside P(b): ``min_j b_j / (|c_j| . hw)``."""
    return float(np.min(b / (np.abs(C) @ half_widths)))


def box_failure(lo: np.ndarray, hi: np.ndarray, half_widths: np.ndarray, margin: float) -> str | None:
    """Why the extents leave the box shrunk by ``margin`` (None: they do not)."""
    over = np.maximum(hi, -lo) / (half_widths * (1.0 - margin))
    k = int(np.argmax(over))
    if over[k] <= 1.0:
        return None
    name = ("e_p", "e_v")[k % 2]
    return f"P reaches |{name}{k // 2 + 1}| = {max(hi[k], -lo[k]):.4g}, outside the box's {half_widths[k]:g}"


def newton_step(b: np.ndarray, h: np.ndarray, duals: np.ndarray, lam: float) -> np.ndarray | None:
    """The fixed point of h's tangent at b: ``b' = (h(b) + L (b' - b)) / lam``, i.e. ``(lam I - L) b' = h - L b``
    (L (m, m) = ``Support.duals``, d h / d b), or None where that system is singular or its solution is not
    finite.  For a linear loop h is concave in b (an LP's value in its right-hand side), so its
    tangent lies above it and the tangent's fixed point is invariant: one step of policy iteration on the
    template (Gaubert et al.'s policy iteration for template domains)."""
    M = lam * np.eye(len(b)) - duals
    try:
        out = np.linalg.solve(M, h - duals @ b)
    except np.linalg.LinAlgError:
        return None
    return out if np.all(np.isfinite(out)) else None


def grow(loop: JointLoop, C: np.ndarray, floor: np.ndarray, half_widths: np.ndarray, spec: GrowSpec = GrowSpec(),
         start: np.ndarray | None = None,
         on_round: Callable[[int, float, float, float, np.ndarray], None] | None = None,
         on_offsets: Callable[[int, np.ndarray], None] | None = None) -> Design:
    """The iteration of the module doc from ``max(floor, start)``; returns the fitting design or the failing one.
    ``on_offsets(k, b)`` after every round that moved on, with the offsets the next round starts from (to keep
    them: a rerun from them resumes the iteration, ``trainer.robust_joint --resume``).

    ``on_round(k, worst h / b, s, reach, row)`` after every round (reach: P's largest extent as a share of the box's
    half-width; row: the worst facet's normal in the box's scaled coordinates, unit length (2N,): which face holds
    the design back).  Every round is one oracle call (``JointLoop.support`` with ``above = lam_accept b``: the MILP
    only where the LP is loose and its bound would matter); while the last round's worst ``h / b`` exceeds
    ``spec.far`` the loose facets take the float64 value at the LP's point instead (no MILP; a lower bound), or
    where larger the value at their maximiser within the linear region of their last round's point (the LP
    with the binaries fixed at that point's pattern: a lower bound that follows the maximiser as P grows).  The
    MILPs prune every node whose bound is at most ``lam b_j`` (below it the step leaves b_j as it is).
    Each round's new b is the plain step ``max(b, h / lam)``, with the module doc's Aitken steps and, where
    ``spec.newton``, at least the tangent's fixed point (``newton_step``) capped at ``NEWTON_CAP`` times the
    plain step, after a round that may solve MILPs near the fixed point (``NEWTON_BELOW``; after a cheap round's
    lower bounds the steps drove perf_n1's P at N = 2, s 0.3, from 0.57 to the box in 25 rounds).  Where
    ``spec.boost`` > 1, a round that may solve
    MILPs near the fixed point (worst ``h / b`` below ``NEWTON_BELOW``) also extrapolates: ``new + (boost - 1)
    (new - b_last)``, b_last the offsets after the last such round.  With ``far`` the cheap rounds settle every
    facet the LP's points see, and the MILP rounds correct the few whose maximiser the LP misses; from one MILP
    round to the next b grows along the iteration's slow mode by a share that falls only slowly (measured on the
    linear loop (1.2, 8) at N = 2: 1.0055, 1.0044, 1.0040, 1.0035), and the extrapolation takes ``boost - 1``
    such cycles at once (above the least fixed point along its slow mode, b is invariant with a margin).  A jump
    that would leave the box is not taken.  An Aitken step is undone where the round after it finds a worst
    ``h / b`` above the round's before it: it overshot the least fixed point across a face whose image then grows
    (the plain steps never pass the least fixed point of ``b = max(b, h(b) / lam)``, since h is monotone and each
    round's h is attained at a state of P, up to the MILP's gap, or a lower bound; from above it the iteration
    cannot come back: at N = 5, s 0.2, one such step took P's reach 0.694 -> 0.857 of the box and the design
    drifted to the box); the iteration goes on from the offsets before the jump, and later Aitken steps take at
    most a quarter of the factor undone.  Any b the design ends with is judged by the exact check, so the boost
    and the Aitken steps change the design's speed, never what is proven."""
    hw = np.asarray(half_widths, dtype=np.float64)
    b = np.maximum(floor, loop.leader_share(C) * 1e-3 + 1e-9) if start is None else np.maximum(floor, start)
    lo = hi = np.zeros_like(hw)
    worst = np.inf
    prev_d: np.ndarray | None = None
    ratios: list[float] = []
    last_exact: np.ndarray | None = None
    witness: np.ndarray | None = None  # (m, 2N): each facet's point of the last round (a state of every later P)
    jumped: tuple[np.ndarray, tuple[np.ndarray, np.ndarray]] | None = None  # the last jump checked, its extents
    aitken_cap = AITKEN_CAP
    undo: tuple[np.ndarray, float, np.ndarray | None, float] | None = None  # before the last Aitken step: the
    # plain step's offsets, that round's worst h / b, its points and the factor taken

    def in_box(jump: np.ndarray) -> bool:
        nonlocal jumped
        jumped = (jump, extents(C, jump))
        return box_failure(*jumped[1], hw, spec.margin) is None

    for k in range(spec.max_rounds):
        try:
            lo, hi = jumped[1] if jumped is not None and np.array_equal(jumped[0], b) else extents(C, b)
            jumped = None
            why = box_failure(lo, hi, hw, spec.margin)
            if why is not None:
                return Design(b, lo, hi, start_scale_of(C, b, hw), k, why)
            cheap = k > 0 and worst > spec.far
            sup = loop.support(C, b, bounds=(lo, hi), above=spec.lam_accept * b, lower=cheap, witness=witness,
                               cutoff=spec.lam * b, tangent=spec.newton and not cheap and worst < NEWTON_BELOW)
        except OracleError as exc:
            return Design(b, lo, hi, 0.0, k, f"the oracle failed: {exc}")
        h = sup.h
        witness = sup.points
        worst = float(np.max(h / b))
        if on_round is not None:
            row = C[int(np.argmax(h / b))] * hw
            on_round(k, worst, start_scale_of(C, b, hw), float(np.max(np.maximum(hi, -lo) / hw)),
                     row / np.linalg.norm(row))
        if worst <= spec.lam_accept and not cheap:
            return Design(b, lo, hi, start_scale_of(C, b, hw), k + 1)
        if undo is not None:
            plain, before, points, factor = undo
            undo = None
            if worst > before:  # the Aitken step overshot: back to the plain step before it
                log.info("  round %d: the Aitken step (x%.3g) raised the worst h/b %.5f -> %.5f; undone", k, factor,
                         before, worst)
                b, worst, witness, aitken_cap = plain, before, points, factor / 4.0
                prev_d = None
                ratios.clear()
                if on_offsets is not None:
                    on_offsets(k, b)
                continue
        new = np.maximum(b, h / spec.lam)
        if spec.boost > 1.0 and not cheap and worst < NEWTON_BELOW:
            if last_exact is not None:
                jump = new + (spec.boost - 1.0) * (new - last_exact)
                if in_box(jump):
                    new = jump
            last_exact = new.copy()
        d = new - b
        if prev_d is not None:
            size, prev = float(np.max(d)), float(np.max(prev_d))
            ratios.append(size / prev if prev > 0.0 else 0.0)
        prev_d = d
        if len(ratios) >= 3 and k % AITKEN_EVERY == AITKEN_EVERY - 1:
            r0, r1, r2 = ratios[-3:]
            if 0.0 < r2 < 1.0 and abs(r2 - r1) < 2e-2 and abs(r1 - r0) < 2e-2:
                factor = min(r2 / (1.0 - r2), aitken_cap)
                jump = new + d * factor
                if in_box(jump):
                    log.info("  round %d: an Aitken step (x%.3g the last step)", k, factor)
                    undo = (np.maximum(floor, new), worst, witness, factor)
                    new, prev_d = jump, None
                    ratios.clear()
        if spec.newton and not cheap and sup.duals is not None and worst < NEWTON_BELOW:
            step = newton_step(b, h, sup.duals, spec.lam)
            if step is not None:
                jump = np.maximum(new, np.minimum(step, NEWTON_CAP * new))
                if in_box(jump):
                    new = jump
        b = np.maximum(floor, new)
        if on_offsets is not None:
            on_offsets(k, b)
    return Design(b, lo, hi, start_scale_of(C, b, hw), spec.max_rounds,
                  f"no fixed point after {spec.max_rounds} rounds")


def largest_start_scale(loop: JointLoop, C: np.ndarray, half_widths: np.ndarray, spec: GrowSpec = GrowSpec(),
                        low: float = 0.0, high: float = 1.0, rel: float = 5e-3, budget_s: float | None = None
                        ) -> tuple[float, Design]:
    """``(s, design)``: the largest start scale s in [low, high] (to ``rel * high``) whose least fixed point fits,
    by bisection (progress logged; no new trial starts after ``budget_s`` seconds: the best so far); raises
    ``ValueError`` where none fits at ``low``."""
    hw = np.asarray(half_widths, dtype=np.float64)
    box = np.abs(C) @ hw
    started = time.perf_counter()

    def trial(s: float, start: np.ndarray | None) -> Design:
        def report(k: int, worst: float, scale: float, reach: float, row: np.ndarray) -> None:
            if k % 10 == 0:
                log.info("  s %.4f round %d: worst h/b %.5f, P's start scale %.4f (%.0f s)", s, k, worst, scale,
                         time.perf_counter() - started)
        design = grow(loop, C, s * box, hw, spec, start, report)
        log.info("s %.4f: %s after %d rounds (%.0f s)", s, "fits" if design.fits else design.failure, design.rounds,
                 time.perf_counter() - started)
        return design

    best = trial(low, None)
    if not best.fits:
        raise ValueError(f"no invariant polytope at start scale {low:g}, a_max {loop.a_max:g} m/s^2: {best.failure}")
    s_lo, s_hi = max(low, best.start_scale), high
    while s_hi - s_lo > rel * high:
        if budget_s is not None and time.perf_counter() - started > budget_s:
            log.info("the search's budget of %.0f s is spent: s in [%.4f, %.4f)", budget_s, s_lo, s_hi)
            break
        mid = 0.5 * (s_lo + s_hi)
        design = trial(mid, best.b)
        if design.fits:
            best, s_lo = design, max(mid, design.start_scale)
        else:
            s_hi = mid
    return s_lo, best


def with_loop(loop: JointLoop, a_max: float) -> JointLoop:
    """The same loop at another leader bound."""
    return replace(loop, a_max=float(a_max))
