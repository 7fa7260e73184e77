"""Compositional (cascade) proofs of a separable certificate: a few MILPs in 4 variables, whatever N is.

A platoon's vehicle i evolves as ``x_i(k+1) = A x_i + B (pi(x_{i-1}) - pi(x_i))`` (paper eq. 5, with
``pi(x_0) = 0`` for the leader), so with ``V(x) = sum_i c_i W(x_i)`` the decrease splits into vehicle
terms ``c_i g(x_{i-1}, x_i)``, where

    g(y, z) = W(A z + B (pi(y) - pi(z))) - (1 - eps2) W(z).

Theorem (``docs/verifier.md``).  Let ``q_i = c_{i+1} / c_i`` (``q_N = 0``), ``B_i`` vehicle i's box, and
``Q_i >= q_i`` the decay a pair MILP proves for vehicle i.  If

1. pair:       ``g(y, z) <= h(y) - Q_i h(z)`` on ``B_{i-1} x B_i`` (vehicle 1: ``y = 0``, ``pi(y) = 0``,
   ``h(y) = 0``),
2. supply:     ``h >= 0`` on every ``B_i``,
3. positivity: ``c_i W(z) >= eps1 ||z||_1`` on ``B_i``,

then ``V(x) >= eps1 ||x||_1`` and ``V(f(x)) <= (1 - eps2) V(x)`` on the region.  Proof: summing (1) with
weights c_i gives ``sum_i c_i g <= sum_{i>=2} c_i h(x_{i-1}) - sum_i c_i Q_i h(x_i)
<= sum_{i>=2} c_i h(x_{i-1}) - sum_{i<N} c_{i+1} h(x_i) = 0`` (by (2), ``c_i Q_i >= c_{i+1}``); summing
(3) gives positivity.  With tolerances: each pair and supply MILP is proven ``<= t`` and each positivity
MILP ``<= t'`` (W units), so the decrease holds up to ``t (sum c_i + sum c_i Q_i) <= 2 t sum c_i`` and the
positivity up to ``t' sum c_i``; ``t = tol / (2 sum c_i)`` and ``t' = tol / sum c_i`` make both ``<= tol``,
the monolithic verifier's meaning of verified.

The parts are planned once with the compiled problem (``verifier.compiled.separable_parts``,
``verifier.compiled.separable_problem``); this module builds and solves their MILPs and re-checks every solver
point in float64.  Everything here reads the compiled ``SeparableProblem``, never the pydantic model.
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numpy as np

from verifier.claims.proven import MIN_TOLERANCE
from verifier.compiled.problem import CompiledNetwork
from verifier.compiled.separable_parts import Part
from verifier.compiled.separable_problem import SeparableProblem
from verifier.encoding.milp import Expr, Milp, MilpBuilder
from verifier.encoding.network import Encoder
from verifier.encoding.operators import L1Norm
from verifier.options import VerifyOptions
from verifier.results import PartResult, Status
from verifier.solvers.deadline import deadline_left
from verifier.solvers.highs_backend import HighsSolver, SolveOptions, SolveStatus
from verifier.strategies.compositional.floors import positivity_from_floor, supply_from_floor
from verifier.strategies.compositional.proof import Floors

log = logging.getLogger(__name__)

Box = tuple[np.ndarray, np.ndarray]


# ---- float64 evaluations (what every solver point is re-checked against) --------------------------------

def _scalar(net: CompiledNetwork, X: np.ndarray) -> np.ndarray:
    return net(np.atleast_2d(np.asarray(X, dtype=np.float64)))[:, 0]


def pair_values(problem: SeparableProblem, Y: np.ndarray | None, Z: np.ndarray, q: float) -> np.ndarray:
    """``g(y, z) - h(y) + q h(z)`` for rows of Y, Z (shape (batch, 2) each; Y None: the leader, y = 0,
    ``pi(y) = 0``, ``h(y) = 0``): shape (batch,), > 0 means the pair condition fails there."""
    W, h, pi, dt = problem.W, problem.h, problem.controller, problem.dt
    Z = np.atleast_2d(np.asarray(Z, dtype=np.float64))
    uz = pi(Z)[:, 0]
    uy = np.zeros_like(uz) if Y is None else pi(np.atleast_2d(np.asarray(Y, dtype=np.float64)))[:, 0]
    nxt = np.stack([Z[:, 0] + dt * Z[:, 1], Z[:, 1] + dt * (uy - uz)], axis=1)
    value = _scalar(W, nxt) - (1.0 - problem.eps2) * _scalar(W, Z) + q * _scalar(h, Z)
    if Y is not None:
        value = value - _scalar(h, np.atleast_2d(Y))
    return value


def part_values(problem: SeparableProblem, part: Part, P: np.ndarray) -> np.ndarray:
    """The value of ``part`` at points P (shape (batch, 4) for a follower's pair, else (batch, 2))."""
    P = np.atleast_2d(np.asarray(P, dtype=np.float64))
    if part.kind == "pair":
        return pair_values(problem, None if part.pred is None else P[:, :2], P[:, -2:], part.q)
    if part.kind == "supply":
        return -_scalar(problem.h, P)
    return part.scale * np.abs(P).sum(axis=1) - _scalar(problem.W, P)


# ---- the MILPs ------------------------------------------------------------------------------------------

def _controller(enc: Encoder, net: CompiledNetwork, x: Expr, lo: np.ndarray, hi: np.ndarray, name: str
                ) -> tuple[Expr, np.ndarray, np.ndarray]:
    """One clamped controller copy: ``u`` (1 row) and its bounds."""
    r, (rlo, rhi) = enc.network(net.layers, net.negative_slope, x, lo, hi, name)
    if net.clamp is not None:
        r, (rlo, rhi) = net.clamp.encode(enc.builder, r, rlo, rhi, enc.stats, share_phases=enc.reductions)
    return r, rlo, rhi


def _scalar_net(enc: Encoder, net: CompiledNetwork, x: Expr, lo: np.ndarray, hi: np.ndarray, name: str,
                sign: float) -> Expr:
    out, _ = enc.network(net.layers, net.negative_slope, x, lo, hi, name, sign)
    return out


def build_part(problem: SeparableProblem, part: Part, method: str = "lp", reductions: bool = True
               ) -> tuple[Milp, int, Encoder]:
    """The MILP ``max value`` of ``part``; its first ``dim`` columns are the point ((y, z) or z).

    Pair: ``W(z') - (1 - eps2) W(z) - h(y) + q h(z)`` with ``z' = A z + B (pi(y) - pi(z))``, two
    controller copies (one for the leader's follower), four networks.  Returns (milp, dim, encoder).
    """
    W, h, pi = problem.W, problem.h, problem.controller
    builder = MilpBuilder()
    enc = Encoder(builder, method, reductions)  # type: ignore[arg-type]
    lo, hi = part.box
    if part.kind == "supply":
        z = builder.add_vars(lo, hi)
        return builder.build(_scalar_net(enc, h, z, lo, hi, "h(z)", -1.0).scale(-1.0)), 2, enc
    if part.kind == "positivity":
        z = builder.add_vars(lo, hi)
        value = (L1Norm.encode(builder, z, lo, hi, enc.stats).scale(part.scale)
                 + _scalar_net(enc, W, z, lo, hi, "W(z)", -1.0).scale(-1.0))
        return builder.build(value), 2, enc
    if part.pred is None:
        z = builder.add_vars(lo, hi)
        uz, uzlo, uzhi = _controller(enc, pi, z, lo, hi, "pi(z)")
        du, dlo, dhi = uz.scale(-1.0), -uzhi, -uzlo
        dim = 2
    else:
        plo, phi = part.pred
        x = builder.add_vars(np.concatenate([plo, lo]), np.concatenate([phi, hi]))
        y, z = x.rows(slice(0, 2)), x.rows(slice(2, 4))
        uy, uylo, uyhi = _controller(enc, pi, y, plo, phi, "pi(y)")
        uz, uzlo, uzhi = _controller(enc, pi, z, lo, hi, "pi(z)")
        du, dlo, dhi = uy + uz.scale(-1.0), uylo - uzhi, uyhi - uzlo
        dim = 4
    value = pair_value(problem, enc, method, z, lo, hi, (du, dlo, dhi), part.q)
    if part.pred is not None:
        value = value + _scalar_net(enc, h, y, part.pred[0], part.pred[1], "h(y)", -1.0).scale(-1.0)
    return builder.build(value), dim, enc


def pair_value(problem: SeparableProblem, enc: Encoder, method: str, z: Expr, lo: np.ndarray, hi: np.ndarray,
               du: tuple[Expr, np.ndarray, np.ndarray], q: float) -> Expr:
    """``W(z') - (1 - eps2) W(z) + q h(z)`` with ``z' = A z + B du`` (``du``: the expression and its bounds),
    z in ``[lo, hi]``: the part of a pair's value that reads vehicle i's own state and its input (the
    predecessor's ``- h(y)`` is added by the caller)."""
    builder, W, h = enc.builder, problem.W, problem.h
    d, dlo, dhi = du
    A, Bm = problem.A2, problem.B2[:, None]
    nxt = z.affine(A) + d.affine(Bm)
    AB = np.hstack([A, Bm])
    nlo = np.maximum(AB, 0) @ np.concatenate([lo, dlo]) + np.minimum(AB, 0) @ np.concatenate([hi, dhi])
    nhi = np.maximum(AB, 0) @ np.concatenate([hi, dhi]) + np.minimum(AB, 0) @ np.concatenate([lo, dlo])
    if method != "ibp":
        slo, shi = builder.interval(nxt)
        nlo, nhi = np.maximum(nlo, slo), np.minimum(nhi, shi)
    value = _scalar_net(enc, W, nxt, nlo, nhi, "W(z')", 1.0)
    value = value + _scalar_net(enc, W, z, lo, hi, "W(z)", -1.0).scale(-(1.0 - problem.eps2))
    if q > 0.0:
        value = value + _scalar_net(enc, h, z, lo, hi, "h(z)", 1.0).scale(q)
    return value


def solve_part(problem: SeparableProblem, part: Part, options: VerifyOptions, tol: float,
               time_limit_s: float | None, cutoff: bool = False) -> PartResult:
    """``_solve_part`` in the part's own units (``part.units``, planned here where None;
    ``verifier.compiled.separable_units``: box and value of size about 1, exact powers of two), the result in
    ``problem``'s units: bounds and tolerance times the part's scale, the worst point re-evaluated in
    float64 on ``problem`` itself (a point that is no violation there is ``unknown``, never ``violated``).
    ``tol``: W's units.  Where ``tol`` is below HiGHS's resolution in the part's units
    (``verifier.claims.proven.MIN_TOLERANCE``), the part is solved for its worst point but is never
    ``verified``: its bound cannot be told from HiGHS's own tolerances."""
    if part.units is None:
        part = problem.plan(part)
    assert part.units is not None
    units, nproblem = problem.in_units(part.units, part.name)
    c, s = units.x_scale, units.w_scale
    reachable = tol / s >= MIN_TOLERANCE
    npart = part if nproblem is problem else replace(
        part, pred=None if part.pred is None else (part.pred[0] / c, part.pred[1] / c),
        box=(part.box[0] / c, part.box[1] / c), scale=part.scale * c / s)
    res = _solve_part(nproblem, npart, options, tol / s, time_limit_s, cutoff and reachable)
    update: dict = {"tolerance": tol, "upper_bound": None if res.upper_bound is None else res.upper_bound * s}
    if res.worst_z is not None:
        y = None if res.worst_y is None else [v * c for v in res.worst_y]
        z = [v * c for v in res.worst_z]
        point = np.asarray(z if y is None else y + z)
        value = float(part_values(problem, part, point)[0])
        update.update(worst_y=y, worst_z=z, worst_value=value)
        if res.status is Status.VIOLATED and not value > 0.0:
            update.update(status=Status.UNKNOWN, message=f"the worst point's value {value:.3g} in the "
                                                         "certificate's units is no violation; " + res.message)
    if res.status is Status.VERIFIED:
        update["message"] = (f"proven max {update['upper_bound']:.3g} <= {tol:.3g} (solved in units z = {c:g} y, "
                             f"value = {s:g} x normalised)")
        if not reachable:
            update.update(status=Status.UNKNOWN, message=(
                f"the claim can absorb only {tol:.3g} here, {tol / s:.3g} in the part's units, below HiGHS's "
                f"resolution {MIN_TOLERANCE:g}: not provable by this MILP (solver bound "
                f"{update['upper_bound']:.3g})"))
    return res.model_copy(update=update)


def _solve_part(problem: SeparableProblem, part: Part, options: VerifyOptions, tol: float,
                time_limit_s: float | None, cutoff: bool = False) -> PartResult:
    """Solve ``part`` to optimality (plain maximisation: the worst value is reported) and re-check the
    solver's point in float64.  ``verified``: proven optimal (or infeasible under the cutoff) with upper
    bound <= tol, whatever the float64 value at the solver's point (a value above 0 but below a proven
    bound is round-off, issue 19); ``violated``: not proven and the float64 value at the point is > 0 (the
    part fails there: a failed pair is not yet a counterexample to the claim); ``unknown`` otherwise.
    ``cutoff``: prune at ``tol``, a yes/no answer about 2x faster (measured on trained 4-neuron nets; the
    worst value is then only the best point found)."""
    started = time.perf_counter()
    milp, dim, enc = build_part(problem, part, options.encoding.bounds, options.encoding.reductions)
    solver = HighsSolver(verbose=options.execution.verbose)
    left = None if time_limit_s is None else max(time_limit_s - (time.perf_counter() - started), 1e-3)
    result = solver.solve(milp, SolveOptions(time_limit_s=left, threads=options.execution.threads,
                                             cutoff=tol if cutoff else None))
    value = y = z = None
    if result.solution is not None:
        lo = part.box[0] if part.pred is None else np.concatenate([part.pred[0], part.box[0]])
        hi = part.box[1] if part.pred is None else np.concatenate([part.pred[1], part.box[1]])
        point = np.clip(result.solution[:dim], lo, hi)
        value = float(part_values(problem, part, point)[0])
        z = [float(v) for v in point[-2:]]
        y = [float(v) for v in point[:2]] if dim == 4 else None
    bound = result.upper_bound
    if result.status in (SolveStatus.OPTIMAL, SolveStatus.CUTOFF) and bound is not None and bound <= tol:
        status, msg = Status.VERIFIED, f"proven max {bound:.3g} <= {tol:.3g}"
    elif value is not None and value > 0.0:
        status, msg = Status.VIOLATED, f"fails at the worst point: value {value:.6g} (float64)"
    else:
        status = Status.UNKNOWN
        msg = ("time limit reached" if result.status is SolveStatus.TIME_LIMIT
               else f"solver ended {result.raw_status}, bound {bound}")
    return PartResult(
        name=part.name, kind=part.kind, vehicles=list(part.vehicles), status=status,
        q=part.q if part.kind == "pair" else None, worst_value=value, upper_bound=bound, worst_y=y, worst_z=z,
        tolerance=tol, binaries=milp.num_binaries, nodes=result.nodes,
        solve_time_s=time.perf_counter() - started, message=msg,
    )


def solve_parts(problem: SeparableProblem, todo: list[int], tolerances: tuple[float, ...], floors: Floors | None,
                h_floors: np.ndarray | None, options: VerifyOptions, deadline: float | None) -> dict[int, PartResult]:
    """``problem.parts[k]`` for every k in ``todo``, each within ``tolerances[k]`` (W's units), in
    ``workers`` threads (HiGHS releases the GIL): from the floors where they prove it
    (``verifier.strategies.compositional.floors``), else by its MILP (``solve_part``) in the time left."""

    def run(k: int) -> PartResult:
        part, tol = problem.parts[k], tolerances[k]
        pre = positivity_from_floor(problem, part, floors, tol) or supply_from_floor(part, h_floors, tol)
        if pre is not None:
            return pre
        res = solve_part(problem, part, options, tol, deadline_left(deadline))
        log.info("%s: %s (%.2f s, %d binaries)", res.name, res.status.value, res.solve_time_s, res.binaries)
        return res

    workers = max(1, min(len(todo), options.execution.worker_count))
    with ThreadPoolExecutor(max_workers=workers) as pool:
        return dict(zip(todo, pool.map(run, todo), strict=True))
