"""The compositional strategy for a separable V: attack, floors, parts, counterexamples, one deadline.

Order of work (issue 19), all under one deadline (``options.search.time_limit_s`` for the whole request):

1. the attack (``verifier.separable_attack``) on V in R^2N for every requested condition: a float64
   violation beyond round-off (``verifier.roundoff``) is ``violated`` at once, no MILP solved;
2. for the decrease, the floors the rate rests on (``verifier.compositional_proof``): the homogeneous hole
   of the closed loop and a proven lower bound of W on the faces of each distinct vehicle box;
3. the parts (``verifier.compositional``), in ``workers`` threads, each with the tolerance the claim can
   absorb in its own units;
4. where a part fails, a real counterexample: the failed part's worst point with the other vehicles at
   rest, then (decrease) the slice MILP of the expanded V, (positivity) the monolithic positivity proof
   of the failing vehicle alone;
5. per condition, a ``ConditionResult`` with its ``proven`` claim (as stated, or a rate); the shared claim
   stage (``verifier.claim_stage``) then applies the same rules to it as to a monolithic result.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from verifier.certificate import Certificate, Layer, Network
from verifier.certificate import PlatoonSystem as _Platoon
from verifier.compositional import (
    SLICE_TIME_LIMIT_S,
    Part,
    _min_w_on_box,
    _slices,
    claim_bound,
    counterexample_candidates,
    max_w_on_box,
    plan_parts,
    slice_counterexample,
    solve_part,
)
from verifier.compositional_proof import (
    Floors,
    Tolerances,
    deadline_left,
    decrease_rate,
    floors_by_box,
    positivity_rate,
    tolerances,
)
from verifier.highs_backend import MIP_ABS_GAP
from verifier.options import CONDITIONS, Condition, VerifyOptions
from verifier.problem import Problem
from verifier.results import ConditionResult, PartResult, RegionOfAttraction, StartBox, Status
from verifier.roa import FACE_TIME_LIMIT_S, SAMPLES
from verifier.roundoff import is_violation
from verifier.scaling import power_of_two
from verifier.separable_attack import attack_separable
from verifier.separable_problem import SeparableProblem, box_key
from verifier.separable_units import PartUnits, function_scale, normalised_certificate, v_scale_of, x_scale_of
from verifier.splitting import contains_origin, homogeneous_scale, slab_boxes
from verifier.start_set import start_words
from verifier.string_ceiling import ceiling_figures

log = logging.getLogger(__name__)

WANTED: dict[str, tuple[str, ...]] = {"positivity": ("positivity",), "decrease": ("pair", "supply")}

SliceVerifier = Callable[[Problem, Condition, VerifyOptions], ConditionResult]
"""``verifier.verify.verify_condition``: the monolithic proof of one condition (passed in, not imported:
``verifier.verify`` imports this module)."""


@dataclass(frozen=True)
class CompositionalOutcome:
    """What the strategy produced: per condition a result (``proven`` set where verified), the region of
    attraction the floors give (None where not computed), and notes for the report."""

    results: dict[str, ConditionResult]
    region: RegionOfAttraction | None
    floors: Floors | None
    problem: SeparableProblem


def box_units(cert: Certificate, lo: np.ndarray, hi: np.ndarray, supply: bool = False
              ) -> tuple[PartUnits, Certificate]:
    """The units where the box and W (``supply``: h) are about 1, and ``cert`` in them (its own units
    where they do not map back exactly)."""
    scale = function_scale(cert, [(lo, hi)], with_w=not supply, with_h=supply)
    units = PartUnits(x_scale_of(cert), power_of_two(scale))
    try:
        return units, normalised_certificate(cert, units)
    except ValueError as exc:
        log.warning("%s: a box MILP solved in the certificate's own units", exc)
        return PartUnits(), cert


def face_minima(cert: Certificate, problem: SeparableProblem, options: VerifyOptions,
                deadline: float | None, supply: bool = False) -> dict[bytes, float | None]:
    """Per distinct vehicle box, a proven lower bound of W (``supply``: of h) on its faces at non-zero bounds
    (None where HiGHS proved nothing in time), each face MILP in units where the box and W (h) are about 1."""
    out: dict[bytes, float | None] = {}
    for (lo, hi), _ in problem.distinct_boxes():
        units, ncert = box_units(cert, lo, hi, supply)
        f_min: float | None = np.inf
        for flo, fhi in slab_boxes(lo, hi, 1.0):
            left = deadline_left(deadline)
            if left is not None and left <= 1e-3:
                f_min = None
                break
            limit = FACE_TIME_LIMIT_S if left is None else min(FACE_TIME_LIMIT_S, left)
            f = _min_w_on_box(ncert, flo / units.x_scale, fhi / units.x_scale, options, limit, supply)
            if f is None:
                f_min = None
                break
            f_min = min(f_min, f * units.w_scale)
        out[box_key((lo, hi))] = f_min
    return out


def positivity_from_floor(problem: SeparableProblem, part: Part, floors: Floors | None, tol: float
                          ) -> PartResult | None:
    """A positivity part proven without its MILP, where W's floor on the faces pays for it: W >= m on the faces
    of B and ``||z||_1 <= L`` on B (L = sum of the largest |bounds|), so ``W >= (m / L) ||z||_1`` on the faces
    and, W being positively homogeneous, on all of B; ``eps1 / c <= m / L`` then proves the part with bound
    0.  None where it does not (the part's MILP decides)."""
    if part.kind != "positivity" or floors is None:
        return None
    idx = np.asarray(part.vehicles) - 1
    m = float(floors.m[idx].min())
    lo, hi = part.box
    L = float(np.maximum(np.abs(lo), np.abs(hi)).sum())
    if not (np.isfinite(m) and m > 0.0 and L > 0.0) or not part.scale * L <= m:
        return None
    return PartResult(name=part.name, kind="positivity", vehicles=list(part.vehicles), status=Status.VERIFIED,
                      upper_bound=0.0, tolerance=tol,
                      message=(f"no MILP: W >= {m:.3g} on the box's faces and ||z||_1 <= {L:.3g}, so W >= "
                               f"{m / L:.3g} ||z||_1 >= eps1 / c ||z||_1 = {part.scale:.3g} ||z||_1 on the box"))


def supply_from_floor(part: Part, h_floors: np.ndarray | None, tol: float) -> PartResult | None:
    """A supply part proven without its MILP: h >= m_h > 0 on the faces of the box and h is positively
    homogeneous, so h >= 0 on the whole box (bound 0).  None where it does not."""
    if part.kind != "supply" or h_floors is None:
        return None
    m = float(h_floors[np.asarray(part.vehicles) - 1].min())
    if not (np.isfinite(m) and m >= 0.0):
        return None
    return PartResult(name=part.name, kind="supply", vehicles=list(part.vehicles), status=Status.VERIFIED,
                      upper_bound=0.0, tolerance=tol,
                      message=f"no MILP: h >= {m:.3g} >= 0 on the box's faces, so h >= 0 on the box (homogeneity)")


def _slice_certificate(cert: Certificate, problem: SeparableProblem, vehicle: int) -> Certificate:
    """Vehicle ``vehicle`` (0-based) alone: an N = 1 certificate with ``V = c_i W`` on its box.  A
    positivity counterexample there, with the others at rest, is one of the platoon's (W(0) = 0)."""
    W = problem.W
    layers = [Layer(weight=Wm.tolist()) for Wm, _ in W.layers[:-1]]
    layers.append(Layer(weight=(problem.weights[vehicle] * W.layers[-1][0]).tolist()))
    lo, hi = problem.box(vehicle)
    return cert.model_copy(update={
        "system": _Platoon(kind="platoon", vehicles=1, dt=problem.dt),
        "lyapunov": Network(activation=cert.lyapunov.activation, layers=layers),
        "region": cert.region.model_copy(update={"lower": lo.tolist(), "upper": hi.tolist()}),
    })


def _counterexample(cert: Certificate, problem: SeparableProblem, condition: Condition,
                    failed: list[tuple[Part, PartResult]], options: VerifyOptions, deadline: float | None,
                    slice_verifier: SliceVerifier | None) -> tuple[np.ndarray | None, float]:
    """A state that violates the claim beyond round-off, from the failed parts (module doc, step 4)."""
    best_x, best_v = None, -np.inf

    def offer(x: np.ndarray, v: float) -> None:
        nonlocal best_x, best_v
        if v > best_v and is_violation(problem, condition, x, v):
            best_x, best_v = x, v

    for part, res in failed:
        X = counterexample_candidates(cert, part, res)
        if X.shape[0]:
            v = problem.violation(condition, X)
            k = int(np.argmax(v))
            offer(X[k], float(v[k]))
    if best_x is not None:
        return best_x, best_v
    for part, _ in failed:
        left = deadline_left(deadline)
        if left is not None and left <= 1e-3:
            break
        if condition == "decrease" and part.kind == "pair":
            for window in _slices(cert, part):
                limit = SLICE_TIME_LIMIT_S if left is None else min(SLICE_TIME_LIMIT_S, left)
                found = slice_counterexample(cert, window, options, limit)
                if found is not None:
                    offer(*found)
        elif condition == "positivity" and slice_verifier is not None:
            i = part.vehicles[0] - 1
            sub = Problem.from_certificate(_slice_certificate(cert, problem, i))
            limit = options.search.time_limit_s
            sub_opts = options.replace(progress=None, time_limit_s=None if left is None else min(left, limit or left))
            r = slice_verifier(sub, "positivity", sub_opts)
            if r.counterexample is not None:
                x = np.clip(np.zeros(problem.state_dim), problem.lower, problem.upper)
                x[2 * i: 2 * i + 2] = r.counterexample
                offer(x, float(problem.violation(condition, x[None, :])[0]))
        if best_x is not None:
            break
    return best_x, best_v


def _common(results: list[PartResult], options: VerifyOptions, v_scale: float, elapsed: float) -> dict:
    return dict(mode=options.claim.mode, tolerance=options.claim.tolerance * v_scale, scale=v_scale,
                binaries=sum(r.binaries for r in results), nodes=sum(r.nodes for r in results),
                subproblems=len(results), bounds=options.encoding.bounds, solve_time_s=elapsed, parts=results)


def _condition_result(cert: Certificate, problem: SeparableProblem, condition: Condition, parts: list[Part],
                      results: list[PartResult], tols: Tolerances, floors: Floors | None, options: VerifyOptions,
                      v_scale: float, started: float, deadline: float | None,
                      slice_verifier: SliceVerifier | None) -> ConditionResult:
    """The verdict of one condition from its parts: violated only by a float64-checked state beyond
    round-off; verified when every part is proven, with the claim ``verifier.compositional_proof`` derives."""
    failed = [(p, r) for p, r in zip(parts, results, strict=True) if r.status is not Status.VERIFIED]
    if failed:
        x, v = _counterexample(cert, problem, condition, failed, options, deadline, slice_verifier)
        names = ", ".join(r.name for _, r in failed)
        common = _common(results, options, v_scale, time.perf_counter() - started)
        if x is not None:
            return ConditionResult(status=Status.VIOLATED, max_violation=v, counterexample=[float(t) for t in x],
                                   message=f"a counterexample found after {names} failed (float64 re-checked); "
                                           "compositional", **common)
        ran_out = "time_limit" if deadline is not None and time.perf_counter() >= deadline else None
        why = "; ".join(dict.fromkeys(f"{r.name}: {r.message}" for _, r in failed))
        return ConditionResult(
            status=Status.UNKNOWN, ran_out=ran_out,  # type: ignore[arg-type]
            message=(f"compositional proof incomplete: {why} (a failed pair condition is not a counterexample to "
                     "the claim; --strategy monolithic is the exact check)"), **common)
    bound = claim_bound(cert, parts, results)
    if condition == "positivity":
        proven = positivity_rate(problem, parts, results)
    else:
        proven = decrease_rate(problem, parts, results, floors if tols.mode == "rate" else None, bound or 0.0)
    return ConditionResult(
        status=Status.VERIFIED, upper_bound=bound, proven=proven,
        message=(f"compositional: {len(results)} parts proven ({sum(r.message.startswith('no MILP') for r in results)} "
                 "by W's floor, the rest by MILP), each within the tolerance its part of the claim "
                 f"absorbs ({tols.reason}; each MILP solved in units where its box and value are about 1, HiGHS "
                 f"mip_abs_gap {MIP_ABS_GAP:g})"),
        **_common(results, options, v_scale, time.perf_counter() - started))


def _attacked(problem: SeparableProblem, condition: Condition, options: VerifyOptions, v_scale: float,
              started: float) -> ConditionResult | None:
    """Step 1: a violated result from the attack, or None."""
    budget = options.search.attack_time_s
    if options.search.time_limit_s is not None:
        budget = min(budget, 0.25 * options.search.time_limit_s)
    if not budget > 0.0:
        return None
    found = attack_separable(problem, condition, budget)
    if found.point is None or not is_violation(problem, condition, found.point, found.violation):
        return None
    return ConditionResult(
        status=Status.VIOLATED, max_violation=found.violation, counterexample=[float(t) for t in found.point],
        message=(f"a counterexample found by the attack (sampling + projected gradient on V in R^{problem.state_dim}, "
                 f"{found.evaluations} evaluations in {found.time_s:.2f} s); no MILP solved; compositional"),
        **_common([], options, v_scale, time.perf_counter() - started))


def separable_start_scale(cert: Certificate, problem: SeparableProblem, rho: float, options: VerifyOptions,
                          deadline: float | None) -> float | None:
    """s*, the largest s with ``s * region`` inside ``{V <= rho}``, soundly from below: V is bias-free and the
    region contains 0, so ``max_{s region} V = s max_region V <= s sum_i c_i U_i`` with ``U_i`` a proven upper
    bound of W on vehicle i's box (one 2-variable MILP per distinct box, in units where the box and W are
    about 1); None where a MILP proved nothing in time."""
    upper: dict[bytes, float] = {}
    for (lo, hi), _ in problem.distinct_boxes():
        units, ncert = box_units(cert, lo, hi)
        left = deadline_left(deadline)
        limit = FACE_TIME_LIMIT_S if left is None else min(FACE_TIME_LIMIT_S, left)
        u = max_w_on_box(ncert, lo / units.x_scale, hi / units.x_scale, options, limit)
        if u is None:
            return None
        upper[box_key((lo, hi))] = u * units.w_scale
    total = float(sum(c * upper[box_key(b)] for c, b in zip(problem.weights, problem.boxes, strict=True)))
    if not total > 0.0:
        return None
    return float(np.nextafter(min(rho / np.nextafter(total, np.inf), 1.0), -np.inf))


def region_from_floors(cert: Certificate, problem: SeparableProblem, floors: Floors) -> RegionOfAttraction | None:
    """rho = min_i c_i m_i (W >= 0 on every box, m_i > 0 its floor on the faces): a boundary point has some
    x_i on the boundary of B_i, so V >= c_i m_i there; the sampled fraction, the per-vehicle levels, and in
    the user's units each vehicle's start allowance and the string-stability ceiling q*
    (``verifier.string_ceiling``)."""
    if not floors.rate_possible or not contains_origin(problem.lower, problem.upper):
        return None
    c = problem.weights
    rho = float(np.min(c * floors.m))
    rho = float(np.nextafter(rho, -np.inf))
    if not np.isfinite(rho) or rho <= 0.0:
        return None
    rng = np.random.default_rng(0)
    X = rng.uniform(problem.lower, problem.upper, size=(SAMPLES, problem.state_dim))
    fraction = float(np.mean(problem.V(X) <= rho))
    q = float(problem.decay_ratios[:-1].max()) if c.shape[0] > 1 else 0.0
    levels = [float(rho / ci) for ci in c]
    fig = ceiling_figures(cert, rho)
    ceiling = "" if fig.q_star is None else f" (this controller's string-stability ceiling is q* = {fig.q_star:.4g})"
    return RegionOfAttraction(
        rho=rho, box_fraction=fraction, decay_q=q, vehicle_levels=levels, q_star=fig.q_star,
        allowance_m=fig.allowance_m, allowance_mps=fig.allowance_mps,
        claim=(
            "{x : V(x) <= rho} lies in the box, is forward invariant and converges exponentially to 0; "
            f"vehicle i alone (the others at rest) may start anywhere with W(x_i) <= rho / c_i, from "
            f"{levels[0]:.3g} (vehicle 1) to {levels[-1]:.3g} (vehicle {c.shape[0]}), since the weights "
            f"decay by q = {q:.4g}{ceiling}; in the user's units vehicle 1 may start within "
            f"{fig.allowance_m[0]:.3g} m and {fig.allowance_mps[0]:.3g} m/s of its reference, vehicle "
            f"{c.shape[0]} within {fig.allowance_m[-1]:.3g} m and {fig.allowance_mps[-1]:.3g} m/s "
            f"(box_fraction from {SAMPLES} uniform samples, seed 0)"
        ),
    )


def verify_compositional(cert: Certificate, options: VerifyOptions,
                         slice_verifier: SliceVerifier | None = None) -> CompositionalOutcome:
    """The compositional strategy (module doc) under one deadline."""
    started = time.perf_counter()
    limit = options.search.time_limit_s
    deadline = None if limit is None else started + limit
    problem = SeparableProblem.from_certificate(cert)
    conditions = sorted(options.claim.conditions, key=CONDITIONS.index)
    v_scale = v_scale_of(cert, problem.distinct_boxes())
    out: dict[str, ConditionResult] = {}
    for condition in conditions:
        found = _attacked(problem, condition, options, v_scale, started)
        if found is not None:
            out[condition] = found
    floors = None
    if any(c not in out for c in conditions):
        hole = 0.0
        if "decrease" in conditions and "decrease" not in out:
            hole = homogeneous_scale(problem, options.encoding.bounds, deadline)  # type: ignore[arg-type]
        floors = Floors(floors_by_box(problem, face_minima(cert, problem, options, deadline)), hole)
    h_floors = None
    if "decrease" in conditions and "decrease" not in out and problem.vehicles > 1:
        h_floors = floors_by_box(problem, face_minima(cert, problem, options, deadline, supply=True))
    planned = plan_parts(cert)
    tols = tolerances(problem, planned, options, v_scale, floors)
    todo = [(k, p) for k, p in enumerate(planned) if any(p.kind in WANTED[c] for c in conditions if c not in out)]

    def run(item: tuple[int, Part]) -> PartResult:
        k, part = item
        pre = positivity_from_floor(problem, part, floors, tols.values[k]) or supply_from_floor(
            part, h_floors, tols.values[k])
        if pre is not None:
            return pre
        res = solve_part(cert, part, options, tols.values[k], deadline_left(deadline))
        log.info("%s: %s (%.2f s, %d binaries)", res.name, res.status.value, res.solve_time_s, res.binaries)
        return res

    workers = max(1, min(len(todo), options.execution.workers or (os.cpu_count() or 1)))
    with ThreadPoolExecutor(max_workers=workers) as pool:
        solved = dict(zip([k for k, _ in todo], pool.map(run, todo), strict=True))
    for condition in conditions:
        if condition in out:
            continue
        idx = [k for k, _ in todo if planned[k].kind in WANTED[condition]]
        out[condition] = _condition_result(cert, problem, condition, [planned[k] for k in idx],
                                           [solved[k] for k in idx], tols, floors, options, v_scale, started,
                                           deadline, slice_verifier)
    region = None
    if floors is not None and all(r.status is Status.VERIFIED for r in out.values()) and (
            set(conditions) == {"positivity", "decrease"}):
        region = region_from_floors(cert, problem, floors)
        if region is not None:
            s = separable_start_scale(cert, problem, region.rho, options, deadline)
            if s is not None and s > 0.0:
                region = region.model_copy(update={
                    "start_scale": s,
                    "start_box": StartBox(lower=[float(v) for v in s * problem.lower],
                                          upper=[float(v) for v in s * problem.upper]),
                    "start_claim": start_words(s, problem.lower, problem.upper)})
    return CompositionalOutcome({c: out[c] for c in options.claim.conditions}, region, floors, problem)
