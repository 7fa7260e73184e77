"""The exact oracle of a coupled polytope's design (issue 30): the clamped closed loop's support over P, by HiGHS.

The platoon's error state ``x = (e_p1 [m], e_v1 [m/s], e_p2, e_v2, ...)`` (shape (2N,), the order of
``verifier.compiled.problem.Problem``: copy i of the controller reads ``x[2i:2i+2]``) moves as

    f(x, a_0) = A x + B u(x) + e a_0,   u_i(x) = pi(x_i) clamped,   e = dt e_(x_12)     (paper eq. 5)

with ``(A, B) = verifier.compiled.linear.platoon_matrices`` and ``|a_0| <= a_max`` [m/s^2].  For a polytope
``P(b) = {x : C x <= b}`` (C (m, 2N)) the support of the next state in facet direction j is

    h_j(b) = max_{x in P(b)} c_j . (A x + B u(x)) + |c_j . e| a_max                        (``JointLoop.support``).

The maximisation is one model per b: x in P(b) (columns bounded by P's bounding box, ``extents``), the N
controller copies by ``verifier.encoding.conditions.encode_copy`` (the verifier's own encoding: the clamp,
the leaky ReLUs with LP bounds over P, the graph-hull rows), re-costed per facet.  ``exact=False`` solves its
LP relaxation: a sound upper bound of h (a relaxation of the exact encoding), about 15x cheaper than the MILP
and measured within 1e-8 of it on perf_n1's loop at N = 2 and 5 (the graph-hull rows make the 2-input copies
nearly exact); ``exact=True`` solves the MILP and widens every proven bound by the solver's resolution
(``verifier.claims.proven.resolution``), the verifier's rule.  Units: C's rows are kept about unit length and
P about the box's size (metres), so the solver's absolute tolerances are of P's scale.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import highspy
import numpy as np

from verifier.claims.proven import resolution
from verifier.claims.robust_polytope_proof import groups
from verifier.compiled.linear import platoon_matrices
from verifier.compiled.problem import CompiledNetwork
from verifier.encoding.conditions import encode_copy
from verifier.encoding.milp import Expr, Milp, MilpBuilder
from verifier.encoding.network import Encoder
from verifier.solvers.enumeration import enumerates
from verifier.solvers.highs_backend import HighsSolver, SolveOptions, SolveStatus

LP_GAP = 1e-7
"""A facet's LP bound within this (relative to its offset) of the exact value at the LP's point is kept."""


class OracleError(ValueError):
    """An LP or MILP of the oracle did not end optimal (P empty or unbounded, or a solver failure)."""


@dataclass(frozen=True)
class Support:
    """``h`` (m,): the support of the next state per facet (the leader's share included); ``points`` (m, 2N):
    the state where each facet's maximum was found (the LP's or MILP's x, inside P up to tolerances);
    ``duals`` (m, m): row j, the LP relaxation's multipliers of P's rows for facet j (``d h_j / d b`` where
    the LP's active set stays), or with ``support(tangent=True)`` those of the LP with the binaries fixed at
    facet j's point; None for the MILP-only ``exact`` support."""

    h: np.ndarray
    points: np.ndarray
    duals: np.ndarray | None = None


@dataclass(frozen=True)
class Estimate:
    """One LP pass over P(b): ``lower`` (m,), the largest float64 value of ``c_j . f(x, a_0)`` over the LP's
    points (states of P: a lower bound of h), and ``upper`` (m,), the LP relaxation's bound (an upper bound)."""

    lower: np.ndarray
    upper: np.ndarray


@dataclass(frozen=True)
class JointLoop:
    """The platoon's closed loop of the module doc: the clamped controller (2 inputs, 1 output), N, dt [s]
    and the leader bound a_max [m/s^2]."""

    net: CompiledNetwork
    vehicles: int
    dt: float
    a_max: float

    @property
    def matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A (2N, 2N), B (2N, N), e (2N,))``."""
        A, B = platoon_matrices(self.vehicles, self.dt)
        e = np.zeros(2 * self.vehicles)
        e[1] = self.dt
        return A, B, e

    def u(self, X: np.ndarray) -> np.ndarray:
        """The commands ``u(X)`` (batch, N) [m/s^2] at the states X (batch, 2N)."""
        X = np.atleast_2d(X)
        return np.stack([self.net(X[:, 2 * i: 2 * i + 2])[:, 0] for i in range(self.vehicles)], axis=1)

    def step(self, X: np.ndarray, a0: np.ndarray | float) -> np.ndarray:
        """``f(X, a_0)`` (batch, 2N) in float64; ``a0`` a scalar or shape (batch,)."""
        A, B, e = self.matrices
        X = np.atleast_2d(X)
        return X @ A.T + self.u(X) @ B.T + np.outer(np.broadcast_to(np.asarray(a0, dtype=np.float64), len(X)), e)

    def leader_share(self, C: np.ndarray) -> np.ndarray:
        """``|c_j . e| a_max`` (m,): the most the leader adds to facet j."""
        return np.abs(C @ self.matrices[2]) * self.a_max

    def support(self, C: np.ndarray, b: np.ndarray, exact: bool = False,
                bounds: tuple[np.ndarray, np.ndarray] | None = None, above: np.ndarray | None = None,
                lower: bool = False, witness: np.ndarray | None = None, cutoff: np.ndarray | None = None,
                tangent: bool = False) -> Support:
        """``h(b)`` of the module doc for every facet; ``bounds``: P(b)'s ``extents`` where already computed.
        ``exact``: every facet by the MILP; else the LP relaxation first, and the MILP only for the facets where
        the LP's bound exceeds the float64 value of ``c_j . f`` at the LP's own point by more than ``LP_GAP``
        (relative to b_j) and, where ``above`` (m,) is given, the LP's bound exceeds ``above_j`` (below it the
        LP's bound is as good for a caller who asks whether h <= above): on perf_n1's loop the relaxation is
        within 1e-8 on small sets but 4% loose where the clamp is active.  Either way an upper bound.
        ``lower``: no MILP; the loose facets get the float64 value at the LP's point (a lower bound of h: the
        design's cheap rounds far from the fixed point); with ``witness`` (m, 2N), states of P (each facet's
        point of an earlier round: P only grows), a loose facet also gets the float64 value at the maximiser of
        the LP with the model's binaries fixed at the witness's pattern (``_pattern_points``: the maximiser
        within the witness's linear region of the loop, which moves as P grows), where that is larger.
        ``cutoff`` (m,), h's units: a MILP of the loose facets prunes every node whose bound is at most
        ``cutoff_j`` (the design's rounds, which need h_j only where it exceeds ``lam b_j``); where it proves
        ``h_j <= cutoff_j`` the facet keeps the float64 value at the LP's point (a lower bound, and no more an
        upper one: never for a proof).  ``tangent``: ``duals`` row j are the multipliers of P's rows in the LP with
        the binaries fixed at the pattern of facet j's point (the slope ``d h_j / d b`` of the linear region where
        h_j's maximiser lies, which the relaxation's multipliers are not where the clamp is active; the design's
        policy-iteration steps).  Raises ``OracleError`` where P(b) is empty or a solve fails."""
        lo, hi = extents(C, b) if bounds is None else bounds
        share = self.leader_share(C)
        if exact:  # no LP pass: every facet on its own group's model
            values, points = self._grouped_milp_values(C, b, lo, hi, np.arange(len(C)))
            return Support(values + share, points)
        milp, nxt = self._model(C, b, lo, hi)
        n, N2 = milp.num_cols, 2 * self.vehicles
        objectives = [(c @ nxt.padded(n), float(c @ nxt.const)) for c in C]
        A, B, _ = self.matrices
        values, points, duals = _lp_values(milp, objectives, len(C))
        points = points[:, :N2]
        found = np.einsum("jk,jk->j", C, points @ A.T + self.u(points) @ B.T)
        matters = np.ones(len(C), bool) if above is None else values + share > above
        loose = np.flatnonzero((values - found > LP_GAP * np.abs(b)) & matters)
        if loose.size and lower:
            values[loose] = found[loose]
            if witness is not None and milp.num_binaries:
                moved, _ = _pattern_points(milp, [objectives[j] for j in loose], witness[loose], len(C))
                X = moved[:, :N2]
                better = np.einsum("jk,jk->j", C[loose], X @ A.T + self.u(X) @ B.T)
                take = better > values[loose]
                values[loose[take]], points[loose[take]] = better[take], X[take]
        elif loose.size:
            cuts = None if cutoff is None else (cutoff - share)[loose]
            exact_values, exact_points = self._grouped_milp_values(C, b, lo, hi, loose, cuts)
            cut = np.isnan(exact_values)
            exact_values[cut], exact_points[cut] = found[loose][cut], points[loose][cut]
            values[loose], points[loose] = exact_values, exact_points
        if tangent and milp.num_binaries:
            _, duals = _pattern_points(milp, objectives, points, len(C))
        return Support(values + share, points, duals)

    def estimate(self, C: np.ndarray, b: np.ndarray, bounds: tuple[np.ndarray, np.ndarray] | None = None,
                 extra: np.ndarray | None = None) -> Estimate:
        """``Estimate`` of h(b) from one LP pass (``extra`` (k, 2N): more states of P to evaluate at)."""
        lo, hi = extents(C, b) if bounds is None else bounds
        milp, nxt = self._model(C, b, lo, hi)
        n, N2 = milp.num_cols, 2 * self.vehicles
        values, points, _ = _lp_values(milp, [(c @ nxt.padded(n), float(c @ nxt.const)) for c in C], len(C))
        X = points[:, :N2] if extra is None else np.vstack([points[:, :N2], extra])
        X = X[np.all(b >= X @ C.T, axis=1)] if len(X) else X
        lower = (self.step(X, 0.0) @ C.T).max(axis=0) if len(X) else np.full(len(C), -np.inf)
        share = self.leader_share(C)
        return Estimate(lower + share, values + share)

    def _grouped_milp_values(self, C: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray, facets: np.ndarray,
                             cutoffs: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``_milp_values`` of ``facets`` (indices into C), each on a model holding only the controller copies
        its objective reads (``c_j B`` nonzero, grouped by the verifier's ``robust_polytope_proof.groups``): a
        copy only defines u_i from x_i, feasible for every x in P, so leaving an unread one out changes no
        maximum, and a facet over two adjacent vehicles costs 3 copies' binaries, not N's.  ``(values, points
        (k, 2N))``."""
        values, points = np.empty(len(facets)), np.empty((len(facets), C.shape[1]))
        for pattern, rows in groups(C[facets] @ self.matrices[1]).items():
            milp, nxt = self._model(C, b, lo, hi, pattern)
            n = milp.num_cols
            objectives = [(c @ nxt.padded(n), float(c @ nxt.const)) for c in C[facets[rows]]]
            v, pts = _milp_values(milp, objectives, None if cutoffs is None else cutoffs[rows])
            values[rows], points[rows] = v, pts[:, :C.shape[1]]
        return values, points

    def _model(self, C: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               copies: tuple[int, ...] | None = None) -> tuple[Milp, Expr]:
        """The model over ``x in P(b)`` (its first 2N columns) and the expression of ``A x + B u(x)``, with the
        controller copies ``copies`` only (None: all; a left-out copy's u counts as 0)."""
        pad = 1e-6 * np.maximum(np.abs(lo), np.abs(hi)) + 1e-9  # the LP extents' tolerance: no point of P cut off
        lo, hi = lo - pad, hi + pad
        builder = MilpBuilder()
        x = builder.add_vars(lo, hi)
        builder.add_constraints(x.affine(C), -np.inf, b)
        nxt = self.encode_next(builder, x, lo, hi, copies)
        return builder.build(Expr(np.zeros((1, builder.num_cols)), np.zeros(1))), nxt

    def encode_next(self, builder: MilpBuilder, x: Expr, lo: np.ndarray, hi: np.ndarray,
                    copies: tuple[int, ...] | None = None) -> Expr:
        """The expression of ``A x + B u(x)`` (2N rows, no leader share) for the state ``x`` (2N rows of
        ``builder``, bounded by ``[lo, hi]``), with the controller copies ``copies`` (None: all; a left-out copy's
        u counts as 0) encoded by the verifier's ``encode_copy`` (LP bounds, graph-hull rows)."""
        A, B, _ = self.matrices
        copies = tuple(range(self.vehicles)) if copies is None else copies
        enc = Encoder(builder, "lp", True)
        us = []
        for i in copies:
            idx = np.array([2 * i, 2 * i + 1])
            u, _, _, _ = encode_copy(enc, self.net, None, x.rows(idx), lo[idx], hi[idx], f"pi(x_{i + 1})")
            us.append(u)
        return x.affine(A) if not copies else x.affine(A) + Expr.concat(us).affine(B[:, list(copies)])


def extents(C: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """P(b)'s bounding box ``(lo, hi)`` (2N,) by 4N LPs (one model re-costed); raises ``OracleError`` where
    P is empty or unbounded."""
    n = C.shape[1]
    builder = MilpBuilder()
    x = builder.add_vars(np.full(n, -np.inf), np.full(n, np.inf))
    builder.add_constraints(x.affine(C), -np.inf, b)
    lp = HighsSolver().solve_lp(builder.build(Expr(np.zeros((1, n)), np.zeros(1))))
    lo, hi = np.empty(n), np.empty(n)
    for k in range(n):
        for sign, out in ((1.0, lo), (-1.0, hi)):
            v = lp.minimize(sign * np.eye(n)[k])
            if v is None:
                raise OracleError(f"P's extent along x[{k}] has no LP optimum (P empty or unbounded)")
            out[k] = sign * v
    return lo, hi


def _lp_values(milp: Milp, objectives: list[tuple[np.ndarray, float]], rows: int
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``max c . v + offset`` over the LP relaxation for each objective, the maximisers (k, cols), and the
    multipliers (k, rows) of the model's first ``rows`` rows (>= 0 on active ``<=`` rows: d value / d rhs)."""
    solver = HighsSolver()
    h = solver.to_highs(milp, relax=True)
    idx = np.arange(milp.num_cols, dtype=np.int32)
    values, points, duals = [], [], []
    for c, offset in objectives:
        h.changeColsCost(milp.num_cols, idx, -np.asarray(c, dtype=np.float64))
        h.changeObjectiveOffset(-float(offset))
        solver.run(h)
        if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:  # once more from scratch (no warm basis):
            h.clearSolver()  # measured once, 1,279 rows at N = 2: "Unknown" after hundreds of warm re-solves
            solver.run(h)
        if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
            raise OracleError(f"the oracle's LP ended {h.modelStatusToString(h.getModelStatus())}")
        values.append(-float(h.getInfo().objective_function_value))
        solution = h.getSolution()
        points.append(np.asarray(solution.col_value, dtype=np.float64))
        duals.append(-np.asarray(solution.row_dual, dtype=np.float64)[:rows])
    return np.array(values), np.array(points), np.array(duals)


def _pattern_points(milp: Milp, objectives: list[tuple[np.ndarray, float]], witness: np.ndarray, rows: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """For each objective and witness state (k, 2N): the maximiser (all columns) of the LP with the model's
    binaries fixed at their values at the witness (``HighsSolver.complete_many``), or the completed witness itself
    where the completion or that LP fails (k, cols); and that LP's multipliers of the model's first ``rows`` rows
    (k, rows; zero where it failed).  With the binaries fixed the encoding is exact on that linear region, so each
    point is a state of P with its network values (up to the LP's tolerances)."""
    solver = HighsSolver()
    h = solver.to_highs(milp, relax=True)
    bins = np.flatnonzero(milp.integrality).astype(np.int32)
    idx = np.arange(milp.num_cols, dtype=np.int32)
    lo, hi = milp.col_lower[bins], milp.col_upper[bins]
    out = np.zeros((len(objectives), milp.num_cols))
    duals = np.zeros((len(objectives), rows))
    completed = solver.complete_many(milp, witness)
    for j, ((c, offset), x, full) in enumerate(zip(objectives, witness, completed, strict=True)):
        if full is None:
            out[j, : len(x)] = x
            continue
        pattern = np.clip(np.round(full[bins]), lo, hi)
        h.changeColsBounds(len(bins), bins, pattern, pattern)
        h.changeColsCost(milp.num_cols, idx, -np.asarray(c, dtype=np.float64))
        h.changeObjectiveOffset(-float(offset))
        solver.run(h)
        ok = h.getModelStatus() == highspy.HighsModelStatus.kOptimal
        solution = h.getSolution()
        out[j] = np.asarray(solution.col_value, dtype=np.float64) if ok else full
        if ok:
            duals[j] = -np.asarray(solution.row_dual, dtype=np.float64)[:rows]
    return out, duals


def _milp_values(milp: Milp, objectives: list[tuple[np.ndarray, float]], cutoffs: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The proven ``max`` of each objective over the MILP, widened by its resolution and rounded up; with
    ``cutoffs`` (one per objective) and a model the solver does not enumerate, each by branch and bound
    pruning nodes at most its cutoff, NaN (and a row of NaN for its point) where the maximum is proven at most
    the cutoff.  A model the solver's rule enumerates (``verifier.solvers.enumeration.enumerates``) is solved by
    ``HighsSolver.solve_objectives``'s enumeration of every assignment (LPs re-solved in place, exact), which on
    perf_n1's loop at N = 2 (5 binaries) is faster than HiGHS's branch and bound (60 to 85 ms per facet); an
    objective whose solve did not end optimal is solved once more alone, on a fresh model, by branch and bound."""
    solver = HighsSolver()
    if cutoffs is not None and milp.num_binaries and not enumerates(milp):  # the enumeration is exact and faster
        return _cut_values(solver, milp, objectives, cutoffs)
    results = solver.solve_objectives(milp, objectives, SolveOptions())
    for j, r in enumerate(results):
        # An LP of the enumeration or of a re-costed model ended badly (measured at N = 3: "Solve error"; at N = 2,
        # 1,394 rows: "Unknown"): that objective alone, on a fresh model, by branch and bound.
        if r.status is not SolveStatus.OPTIMAL:
            c, offset = objectives[j]
            results[j] = solver.solve(dataclasses.replace(milp, c=np.asarray(c, dtype=np.float64),
                                                          offset=float(offset)), SolveOptions())
    values, points = [], []
    for r in results:
        if r.status is not SolveStatus.OPTIMAL or r.upper_bound is None or r.solution is None:
            raise OracleError(f"the oracle's MILP ended {r.raw_status}")
        values.append(math.nextafter(r.upper_bound + resolution(r.upper_bound), math.inf))
        points.append(r.solution)
    return np.array(values), np.array(points)


def _cut_values(solver: HighsSolver, milp: Milp, objectives: list[tuple[np.ndarray, float]], cutoffs: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """``_milp_values`` under per-objective cutoffs: each objective on its own model by ``HighsSolver.solve``."""
    values, points = [], []
    for (c, offset), cut in zip(objectives, cutoffs, strict=True):
        r = solver.solve(dataclasses.replace(milp, c=np.asarray(c, dtype=np.float64), offset=float(offset)),
                         SolveOptions(cutoff=float(cut)))
        if r.status is SolveStatus.CUTOFF:
            values.append(math.nan)
            points.append(np.full(milp.num_cols, math.nan))
            continue
        if r.status is not SolveStatus.OPTIMAL or r.upper_bound is None or r.solution is None:
            raise OracleError(f"the oracle's MILP ended {r.raw_status}")
        values.append(math.nextafter(r.upper_bound + resolution(r.upper_bound), math.inf))
        points.append(r.solution)
    return np.array(values), np.array(points)
