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

Vehicles are grouped by their pair of boxes ``(B_{i-1}, B_i)``: one MILP per group, proven with the
group's largest ``q_i`` (a larger Q is the stronger claim, since ``h >= 0``), so the paper's box needs
three pair MILPs (vehicle 1, vehicle 2, vehicles 3..N), one supply and two positivity MILPs.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace

import numpy as np

from verifier.certificate import Certificate, Layer, Network, PlatoonSystem, SeparableLyapunov
from verifier.claims import MIN_TOLERANCE
from verifier.encoding import Encoder
from verifier.highs_backend import MIP_FEASIBILITY_TOL, HighsSolver, SolveOptions, SolveStatus
from verifier.milp import Expr, Milp, MilpBuilder
from verifier.operators import L1Norm
from verifier.options import Condition, VerifyOptions
from verifier.problem import CompiledNetwork, Problem, separable_network
from verifier.results import (
    PartKind,
    PartResult,
    Status,
)
from verifier.scaling import normalised, power_of_two
from verifier.separable_units import PartUnits, function_scale, normalised_certificate, x_scale_of
from verifier.subproblem import BoxTask, solve_box

log = logging.getLogger(__name__)

Box = tuple[np.ndarray, np.ndarray]


@dataclass(frozen=True)
class Part:
    """One small MILP to solve: its kind, the vehicles (1-based) it covers and its boxes.

    ``pred``: the predecessor's box (None: vehicle 1, predecessor the leader); ``box``: the vehicle's;
    ``q``: the decay of a pair condition; ``scale``: ``eps1 / c`` of a positivity condition.
    """

    kind: PartKind
    vehicles: tuple[int, ...]
    pred: Box | None
    box: Box
    q: float = 0.0
    scale: float = 0.0

    @property
    def name(self) -> str:
        v = self.vehicles
        span = f"vehicle {v[0]}" if len(v) == 1 else f"vehicles {_ranges(v)}"
        return f"{self.kind} {span}"


def _ranges(v: tuple[int, ...]) -> str:
    """``1-3,5`` for (1, 2, 3, 5)."""
    out, start = [], v[0]
    for a, b in zip(v, v[1:] + (None,), strict=True):
        if b != a + 1:
            out.append(str(start) if start == a else f"{start}-{a}")
            start = b
    return ",".join(out)


def separable(cert: Certificate) -> SeparableLyapunov:
    """The separable V of ``cert``; raises ``ValueError`` for a network V."""
    if not isinstance(cert.lyapunov, SeparableLyapunov) or not isinstance(cert.system, PlatoonSystem):
        raise ValueError("the compositional strategy needs a separable V (lyapunov.kind: separable)")
    return cert.lyapunov


def vehicle_boxes(cert: Certificate) -> list[Box]:
    """``B_i`` for i = 1..N: the region's coordinates ``2(i-1), 2(i-1)+1``."""
    lower, upper = cert.region.arrays()
    return [(lower[2 * i: 2 * i + 2], upper[2 * i: 2 * i + 2]) for i in range(lower.shape[0] // 2)]


def decay_ratios(lyap: SeparableLyapunov) -> np.ndarray:
    """``q_i = c_{i+1} / c_i`` for i = 1..N, with ``q_N = 0``: shape (N,)."""
    c = np.asarray(lyap.weights, dtype=np.float64)
    return np.append(c[1:] / c[:-1], 0.0)


def _key(box: Box | None) -> bytes:
    return b"leader" if box is None else np.concatenate(box).tobytes()


def plan_parts(cert: Certificate) -> list[Part]:
    """The distinct MILPs of the theorem: pairs grouped by ``(B_{i-1}, B_i)``, supply and positivity by
    ``B_i`` (positivity with the group's smallest c_i, the strongest)."""
    lyap = separable(cert)
    boxes = vehicle_boxes(cert)
    q = decay_ratios(lyap)
    c = np.asarray(lyap.weights, dtype=np.float64)
    pairs: dict[bytes, list[int]] = {}
    own: dict[bytes, list[int]] = {}
    for i, box in enumerate(boxes):
        pred = None if i == 0 else boxes[i - 1]
        pairs.setdefault(_key(pred) + b"|" + _key(box), []).append(i)
        own.setdefault(_key(box), []).append(i)
    parts = []
    for idx in pairs.values():
        i = idx[0]
        parts.append(Part("pair", tuple(j + 1 for j in idx), None if i == 0 else boxes[i - 1], boxes[i],
                          q=float(q[idx].max())))
    for idx in own.values():  # vehicle N's supply enters with weight Q_N = 0: not needed
        sup = [j for j in idx if j < len(boxes) - 1]
        if sup:
            parts.append(Part("supply", tuple(j + 1 for j in sup), None, boxes[sup[0]]))
    for idx in own.values():
        parts.append(Part("positivity", tuple(j + 1 for j in idx), None, boxes[idx[0]],
                          scale=cert.eps1 / float(c[idx].min())))
    return parts


# ---- float64 evaluations (what every solver point is re-checked against) --------------------------------

def _compiled(net: Network) -> CompiledNetwork:
    return CompiledNetwork.from_model(net)


def _scalar(net: Network, X: np.ndarray) -> np.ndarray:
    return _compiled(net)(np.atleast_2d(np.asarray(X, dtype=np.float64)))[:, 0]


def separable_values(cert: Certificate, X: np.ndarray) -> np.ndarray:
    """``V(X) = sum_i c_i W(x_i)`` with x_i = X[:, 2i:2i+2]: shape ``(batch,)``."""
    lyap = separable(cert)
    X = np.atleast_2d(np.asarray(X, dtype=np.float64))
    per = _scalar(lyap.network, X.reshape(-1, 2)).reshape(X.shape[0], len(lyap.weights))
    return per @ np.asarray(lyap.weights, dtype=np.float64)


def claim_violation(cert: Certificate, condition: Condition, X: np.ndarray) -> np.ndarray:
    """The claim's violation (paper eq. 7) at states X (batch, 2N) of the platoon, in float64."""
    return Problem.from_certificate(cert).violation(condition, X)


def pair_values(cert: Certificate, Y: np.ndarray | None, Z: np.ndarray, q: float) -> np.ndarray:
    """``g(y, z) - h(y) + q h(z)`` for rows of Y, Z (shape (batch, 2) each; Y None: the leader, y = 0,
    ``pi(y) = 0``, ``h(y) = 0``): shape (batch,), > 0 means the pair condition fails there."""
    lyap = separable(cert)
    W, h = lyap.network, lyap.supply
    dt = cert.system.dt
    Z = np.atleast_2d(np.asarray(Z, dtype=np.float64))
    pi = _compiled(cert.controller)
    uz = pi(Z)[:, 0]
    uy = np.zeros_like(uz) if Y is None else pi(np.atleast_2d(np.asarray(Y, dtype=np.float64)))[:, 0]
    nxt = np.stack([Z[:, 0] + dt * Z[:, 1], Z[:, 1] + dt * (uy - uz)], axis=1)
    value = _scalar(W, nxt) - (1.0 - cert.eps2) * _scalar(W, Z) + q * _scalar(h, Z)
    if Y is not None:
        value = value - _scalar(h, np.atleast_2d(Y))
    return value


def part_values(cert: Certificate, part: Part, P: np.ndarray) -> np.ndarray:
    """The value of ``part`` at points P (shape (batch, 4) for a follower's pair, else (batch, 2))."""
    P = np.atleast_2d(np.asarray(P, dtype=np.float64))
    lyap = separable(cert)
    if part.kind == "pair":
        return pair_values(cert, None if part.pred is None else P[:, :2], P[:, -2:], part.q)
    if part.kind == "supply":
        return -_scalar(lyap.supply, P)
    return part.scale * np.abs(P).sum(axis=1) - _scalar(lyap.network, P)


# ---- the MILPs ------------------------------------------------------------------------------------------

def _controller(enc: Encoder, cert: Certificate, x: Expr, lo: np.ndarray, hi: np.ndarray, name: str
                ) -> tuple[Expr, np.ndarray, np.ndarray]:
    """One clamped controller copy: ``u`` (1 row) and its bounds."""
    net = _compiled(cert.controller)
    r, (rlo, rhi) = enc.network(net.layers, net.negative_slope, x, lo, hi, name)
    if net.clamp is not None:
        r, (rlo, rhi) = net.clamp.encode(enc.builder, r, rlo, rhi, enc.stats, share_phases=enc.reductions)
    return r, rlo, rhi


def _scalar_net(enc: Encoder, net: Network, x: Expr, lo: np.ndarray, hi: np.ndarray, name: str,
                sign: float) -> Expr:
    c = _compiled(net)
    out, _ = enc.network(c.layers, c.negative_slope, x, lo, hi, name, sign)
    return out


def build_part(cert: Certificate, part: Part, method: str = "lp", reductions: bool = True
               ) -> tuple[Milp, int, Encoder]:
    """The MILP ``max value`` of ``part``; its first ``dim`` columns are the point ((y, z) or z).

    Pair: ``W(z') - (1 - eps2) W(z) - h(y) + q h(z)`` with ``z' = A z + B (pi(y) - pi(z))``, two
    controller copies (one for the leader's follower), four networks.  Returns (milp, dim, encoder).
    """
    lyap = separable(cert)
    W, h = lyap.network, lyap.supply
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
    dt = cert.system.dt
    A = np.array([[1.0, dt], [0.0, 1.0]])
    Bm = np.array([[0.0], [dt]])
    if part.pred is None:
        z = builder.add_vars(lo, hi)
        uz, uzlo, uzhi = _controller(enc, cert, z, lo, hi, "pi(z)")
        du, dlo, dhi = uz.scale(-1.0), -uzhi, -uzlo
        dim = 2
    else:
        plo, phi = part.pred
        x = builder.add_vars(np.concatenate([plo, lo]), np.concatenate([phi, hi]))
        y, z = x.rows(slice(0, 2)), x.rows(slice(2, 4))
        uy, uylo, uyhi = _controller(enc, cert, y, plo, phi, "pi(y)")
        uz, uzlo, uzhi = _controller(enc, cert, z, lo, hi, "pi(z)")
        du, dlo, dhi = uy + uz.scale(-1.0), uylo - uzhi, uyhi - uzlo
        dim = 4
    nxt = z.affine(A) + du.affine(Bm)
    AB = np.hstack([A, Bm])
    nlo = np.maximum(AB, 0) @ np.concatenate([lo, dlo]) + np.minimum(AB, 0) @ np.concatenate([hi, dhi])
    nhi = np.maximum(AB, 0) @ np.concatenate([hi, dhi]) + np.minimum(AB, 0) @ np.concatenate([lo, dlo])
    if method != "ibp":
        slo, shi = builder.interval(nxt)
        nlo, nhi = np.maximum(nlo, slo), np.minimum(nhi, shi)
    value = _scalar_net(enc, W, nxt, nlo, nhi, "W(z')", 1.0)
    value = value + _scalar_net(enc, W, z, lo, hi, "W(z)", -1.0).scale(-(1.0 - cert.eps2))
    if part.q > 0.0:
        value = value + _scalar_net(enc, h, z, lo, hi, "h(z)", 1.0).scale(part.q)
    if part.pred is not None:
        value = value + _scalar_net(enc, h, y, part.pred[0], part.pred[1], "h(y)", -1.0).scale(-1.0)
    return builder.build(value), dim, enc


def group_decays(parts: list[Part], N: int) -> np.ndarray:
    """``Q_i``, the decay vehicle i's pair MILP is proven with: shape (N,)."""
    Q = np.zeros(N)
    for p in parts:
        if p.kind == "pair":
            Q[np.asarray(p.vehicles) - 1] = p.q
    return Q


def claim_bound(cert: Certificate, parts: list[Part], results: list[PartResult]) -> float | None:
    """The proven bound on the claim's violation (V units) that the parts' bounds give (module doc)."""
    c = np.asarray(separable(cert).weights, dtype=np.float64)
    Q = group_decays(parts, c.shape[0])
    total = 0.0
    for p, r in zip(parts, results, strict=True):
        if r.upper_bound is None:
            return None
        idx = np.asarray(p.vehicles) - 1
        weight = float((c[idx] * Q[idx]).sum()) if p.kind == "supply" else float(c[idx].sum())
        total += max(r.upper_bound, 0.0) * weight
    return total


def part_scale(cert: Certificate, part: Part) -> float:
    """The part's value scale on its boxes (``verifier.separable_units.function_scale``): W's, and h's only
    where h enters the part (a pair with a predecessor or q > 0, a supply), and the positivity term."""
    boxes = [part.box] if part.pred is None else [part.pred, part.box]
    uses_w = part.kind != "supply"
    uses_h = part.kind == "supply" or (part.kind == "pair" and (part.pred is not None or part.q > 0.0))
    return function_scale(cert, boxes, part.scale, with_w=uses_w, with_h=uses_h)


def solve_part(cert: Certificate, part: Part, options: VerifyOptions, tol: float,
               time_limit_s: float | None, cutoff: bool = False) -> PartResult:
    """``_solve_part`` in the part's own units (``verifier.separable_units``: box and value of size about 1,
    exact powers of two), the result in ``cert``'s units: bounds and tolerance times the part's scale, the
    worst point re-evaluated in float64 on ``cert`` itself (a point that is no violation there is
    ``unknown``, never ``violated``).  ``tol``: W's units.  Where ``tol`` is below HiGHS's resolution in the
    part's units (``verifier.claims.MIN_TOLERANCE``), the part is solved for its worst point but is never
    ``verified``: its bound cannot be told from HiGHS's own tolerances."""
    units = PartUnits(x_scale_of(cert), power_of_two(part_scale(cert, part)))
    try:
        ncert = normalised_certificate(cert, units)
    except ValueError as exc:
        log.warning("%s: %s solved in the certificate's own units", exc, part.name)
        units, ncert = PartUnits(), cert
    c, s = units.x_scale, units.w_scale
    reachable = tol / s >= MIN_TOLERANCE
    if units == PartUnits():
        res = _solve_part(cert, part, options, tol, time_limit_s, cutoff and reachable)
    else:
        npart = replace(part, pred=None if part.pred is None else (part.pred[0] / c, part.pred[1] / c),
                        box=(part.box[0] / c, part.box[1] / c), scale=part.scale * c / s)
        res = _solve_part(ncert, npart, options, tol / s, time_limit_s, cutoff and reachable)
    update: dict = {"tolerance": tol, "upper_bound": None if res.upper_bound is None else res.upper_bound * s}
    if res.worst_z is not None:
        y = None if res.worst_y is None else [v * c for v in res.worst_y]
        z = [v * c for v in res.worst_z]
        point = np.asarray(z if y is None else y + z)
        value = float(part_values(cert, part, point)[0])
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


def _solve_part(cert: Certificate, part: Part, options: VerifyOptions, tol: float,
                time_limit_s: float | None, cutoff: bool = False) -> PartResult:
    """Solve ``part`` to optimality (plain maximisation: the worst value is reported) and re-check the
    solver's point in float64.  ``verified``: proven optimal (or infeasible under the cutoff) with upper
    bound <= tol, whatever the float64 value at the solver's point (a value above 0 but below a proven
    bound is round-off, issue 19); ``violated``: not proven and the float64 value at the point is > 0 (the
    part fails there: a failed pair is not yet a counterexample to the claim); ``unknown`` otherwise.
    ``cutoff``: prune at ``tol``, a yes/no answer about 2x faster (measured on trained 4-neuron nets; the
    worst value is then only the best point found)."""
    started = time.perf_counter()
    milp, dim, enc = build_part(cert, part, options.encoding.bounds, options.encoding.reductions)
    solver = HighsSolver(verbose=options.execution.verbose)
    left = None if time_limit_s is None else max(time_limit_s - (time.perf_counter() - started), 1e-3)
    result = solver.solve(milp, SolveOptions(time_limit_s=left, threads=options.execution.threads,
                                             cutoff=tol if cutoff else None))
    value = y = z = None
    if result.solution is not None:
        lo = part.box[0] if part.pred is None else np.concatenate([part.pred[0], part.box[0]])
        hi = part.box[1] if part.pred is None else np.concatenate([part.pred[1], part.box[1]])
        point = np.clip(result.solution[:dim], lo, hi)
        value = float(part_values(cert, part, point)[0])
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


# ---- from failed parts to real counterexamples ----------------------------------------------------------

def _rest(cert: Certificate) -> np.ndarray:
    """Every vehicle at rest (x_i = 0), clipped into its box: shape (2N,)."""
    lower, upper = cert.region.arrays()
    return np.clip(np.zeros_like(lower), lower, upper)


def counterexample_candidates(cert: Certificate, part: Part, res: PartResult) -> np.ndarray:
    """States x (shape (k, 2N)) built from a failed part's worst point, the other vehicles at rest:
    a pair's (y, z) at vehicles (i-1, i), a positivity point at vehicle i, for every i the part covers."""
    if res.worst_z is None or part.kind == "supply":
        return np.zeros((0, 2 * cert.system.vehicles))
    rows = []
    for i in part.vehicles:
        x = _rest(cert)
        x[2 * (i - 1): 2 * i] = res.worst_z
        if part.kind == "pair" and res.worst_y is not None and i >= 2:
            x[2 * (i - 2): 2 * (i - 1)] = res.worst_y
        rows.append(x)
    return np.asarray(rows)


SLICE_TIME_LIMIT_S = 60.0
"""Seconds for each slice MILP that looks for a real counterexample after a pair condition failed (at
most the condition's time limit)."""


def slice_counterexample(cert: Certificate, vehicles: tuple[int, ...], options: VerifyOptions,
                         time_limit_s: float) -> tuple[np.ndarray, float] | None:
    """The decrease MILP of the expanded V on the slice where only ``vehicles`` (1-based) move and the
    others are at rest: an exact search for a state x that violates the claim (float64 re-checked by
    ``solve_box``).  Returns (x, violation > 0) or None."""
    lower, upper = cert.region.arrays()
    rest = _rest(cert)
    lo, hi = rest.copy(), rest.copy()
    for i in vehicles:
        sl = slice(2 * (i - 1), 2 * i)
        lo[sl], hi[sl] = lower[sl], upper[sl]
    sub = options.replace(split="none", split_after_s=None, progress=None)
    units, problem = normalised(Problem.from_certificate(cert))  # issue 15's units (verifier.scaling)
    c = units.x_scale
    out = solve_box(problem, "decrease", BoxTask(lo / c, hi / c), sub, sub.claim.tolerance, time_limit_s)
    if out.violation is not None and out.violation > 0.0 and out.point is not None:
        x = np.clip(np.asarray(out.point, dtype=np.float64) * c, lower, upper)
        v = float(claim_violation(cert, "decrease", x[None, :])[0])  # re-checked in the certificate's units
        if v > 0.0:
            return x, v
    return None


def _slices(cert: Certificate, part: Part) -> list[tuple[int, ...]]:
    """Vehicle windows to search when ``part`` fails: (i-1, i) for its first and last vehicle i."""
    out = []
    for i in dict.fromkeys((part.vehicles[0], part.vehicles[-1])):
        out.append((i,) if i == 1 else (i - 1, i))
    return out


# ---- the monolithic expansion (the cross-check) ---------------------------------------------------------

def expand(cert: Certificate) -> Certificate:
    """The same claim with V as one network ``R^2N -> R`` (``problem.separable_network``: exact,
    ``V(x) = sum_i c_i W(x_i)``) as a certificate document; h is dropped."""
    lyap = separable(cert)
    layers = [Layer(weight=W.tolist()) for W, _ in separable_network(lyap).layers]
    net = Network(activation=lyap.activation, layers=layers)
    return cert.model_copy(update={"lyapunov": net})


# ---- region of attraction -------------------------------------------------------------------------------

def max_w_on_box(cert: Certificate, lo: np.ndarray, hi: np.ndarray, options: VerifyOptions,
                 time_limit_s: float) -> float | None:
    """A proven upper bound on ``max W`` over the box (None if HiGHS proved nothing), widened by HiGHS's
    feasibility tolerance like ``_min_w_on_box``."""
    W = separable(cert).network
    builder = MilpBuilder()
    enc = Encoder(builder, options.encoding.bounds, options.encoding.reductions)
    z = builder.add_vars(lo, hi)
    value = _scalar_net(enc, W, z, lo, hi, "W(z)", 1.0)
    solver = HighsSolver(verbose=options.execution.verbose)
    result = solver.solve(builder.build(value),
                          SolveOptions(time_limit_s=time_limit_s, threads=options.execution.threads))
    if result.upper_bound is None:
        return None
    return result.upper_bound + MIP_FEASIBILITY_TOL * (1.0 + abs(result.upper_bound))


def _min_w_on_box(cert: Certificate, lo: np.ndarray, hi: np.ndarray, options: VerifyOptions,
                  time_limit_s: float, supply: bool = False) -> float | None:
    """A proven lower bound on ``min W`` (``supply``: ``min h``) over the box (None if HiGHS proved nothing)."""
    W = separable(cert).supply if supply else separable(cert).network
    builder = MilpBuilder()
    enc = Encoder(builder, options.encoding.bounds, options.encoding.reductions)
    z = builder.add_vars(lo, hi)
    value = _scalar_net(enc, W, z, lo, hi, "W(z)", -1.0)
    solver = HighsSolver(verbose=options.execution.verbose)
    result = solver.solve(builder.build(value.scale(-1.0)),
                          SolveOptions(time_limit_s=time_limit_s, threads=options.execution.threads))
    if result.upper_bound is None:
        return None
    # HiGHS's bounds hold up to its feasibility tolerance: widen by it (measured: the monolithic face MILPs
    # of a 5-vehicle twin put min V 0.8e-9 above a sampled boundary point of V = 4.7e-9)
    return -result.upper_bound - MIP_FEASIBILITY_TOL * (1.0 + abs(result.upper_bound))
