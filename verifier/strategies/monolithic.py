"""The monolithic strategy: every condition of a compiled ``Problem`` on its whole region.

For each condition: plan the sub-boxes (``verifier.encoding.splitting``), build each MILP
(``verifier.encoding.conditions``), solve them with HiGHS (``verifier.solvers.highs_backend``), in parallel threads
(HiGHS releases the GIL) or on a Ray cluster (``verifier.solvers.ray_executor``), and re-evaluate every solver point in
float64
(``verifier.compiled.problem``).  The verdict rules:

* ``violated``: some point's float64 re-evaluated violation is > 0 (a refutation, whatever the solver
  status);
* ``verified``: every sub-problem ended proven (optimal, or infeasible under the cutoff) with its
  proven upper bound <= ``tolerance``; never from a time limit;
* ``unknown``: anything else, with the best bound and best point so far.

Where V's values spread over so many decades that the face/slab plan's tolerance cannot keep the proven
eps within ``max_eps_loss`` (its cap below ``MIN_TOLERANCE``), positivity is proven by the block-box plan
(``verifier.strategies.block_box``) and the decrease on the homogeneous hole by the level-set plan
(``verifier.strategies.level_set``), with tolerances relative to eps1 on each face, resp. to V on a level set; the
same verdict rules apply.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from verifier.claims.proven import MIN_TOLERANCE, decrease_claim, positivity_claim
from verifier.claims.roa import region_of_attraction
from verifier.claims.robust import robust_conditions
from verifier.claims.start_set import with_start_set
from verifier.claims.sublevel import sublevel_conditions, sublevel_region
from verifier.compiled.problem import Problem
from verifier.compiled.scaling import Units, normalise, normalised
from verifier.encoding.splitting import SplitPlan, plan_split
from verifier.kinds import Check
from verifier.options import CONDITIONS, Condition, ProgressCallback, VerifyOptions
from verifier.progress import Progress
from verifier.results import ConditionResult, RegionOfAttraction, Status
from verifier.solvers.highs_backend import MIP_ABS_GAP, MIP_FEASIBILITY_TOL
from verifier.solvers.ray_executor import run_ray
from verifier.solvers.subproblem import BoxTask, plan_tasks
from verifier.strategies.attack import AttackResult, attack, polish
from verifier.strategies.block_box import block_box_claim, positivity_result
from verifier.strategies.driver import Driver, ProgressReporter, conclusive, race, run_threads
from verifier.strategies.level_set import level_set_claim, level_set_result
from verifier.strategies.monolithic_plan import claim_tolerance, needs_level_set, rate_cap


def prove_monolithic(problem: Problem, options: VerifyOptions) -> tuple[dict[str, ConditionResult],
                                                                     RegionOfAttraction | None]:
    """The monolithic strategy: every condition on the whole region, then rho where both are verified."""
    units, nproblem = normalised(problem)
    conditions = options.claim.conditions
    results: dict[str, ConditionResult] = {}
    eps1_proven = None
    for c in sorted(conditions, key=CONDITIONS.index):  # positivity first: decrease's claim uses it
        _started(options, c)
        if c == "decrease" and problem.level is not None:  # the sublevel claim: decrease and invariance on S
            sub = sublevel_conditions(problem, units, options, eps1_proven)
            if problem.disturbance is not None:  # the robust claim (verifier.claims.robust): every admissible d
                sub.update(robust_conditions(problem, units, options))
            _finished(options, sub)
            results.update(sub)
            break
        results[c] = verify_condition(problem, c, options, units, eps1_proven)
        proven = results[c].proven
        if c == "positivity" and proven is not None:
            eps1_proven = proven.eps
    roa = None
    if all(r.status is Status.VERIFIED for r in results.values()) and set(conditions) == {"positivity", "decrease"}:
        roa = region_of_attraction(nproblem, options) if problem.level is None else sublevel_region(nproblem)
        if roa is not None:
            roa = with_start_set(roa, problem, nproblem, options)  # s* (verifier.claims.start_set)
            roa = roa.model_copy(update={"rho": roa.rho * units.v_scale})
            dec = results["decrease"]
            if (problem.level is None and dec.proven is not None  # the box claim only
                    and dec.proven.hole_scale is not None and dec.upper_bound is not None):
                # rho bounds V on the faces far better than eps1 * r: a sharper rate (verifier.claims.proven)
                sharper = decrease_claim(problem, dec.upper_bound, dec.proven.hole_scale, eps1_proven, roa.rho)
                if dec.proven.eps is None or (sharper.eps is not None and sharper.eps > dec.proven.eps):
                    results["decrease"] = dec.model_copy(update={"proven": sharper})
    wanted = [c for c in conditions] + [c for c in results if c not in conditions]  # the sublevel, robust claims
    return {c: results[c] for c in wanted}, roa


def _started(options: VerifyOptions, condition: Check) -> None:
    """Tell the progress listener that ``condition`` starts (a job's progress moves on even where the
    condition's solves report nothing, e.g. one that finishes before HiGHS's first progress callback)."""
    if options.execution.progress is not None:
        options.execution.progress(Progress(condition, 0.0, None, None, 0))


def _finished(options: VerifyOptions, results: dict[str, ConditionResult]) -> None:
    """The final figures of conditions whose solves report no progress of their own (the sublevel claim's
    decrease and invariance, ``verifier.claims.sublevel``), in order: the listener hears each of them."""
    progress = options.execution.progress
    if progress is None:
        return
    for name, r in results.items():
        violation = r.max_violation if r.status is Status.VIOLATED else None
        progress(Progress(name, r.solve_time_s, r.upper_bound, violation, r.nodes))  # type: ignore[arg-type]


def _attack(problem: Problem, condition: Condition, options: VerifyOptions, started: float) -> AttackResult | None:
    """The attack on the whole region (``verifier.strategies.attack``) within ``attack_time_s`` (a quarter of the time
    limit at most): prove mode one round of sampling and PGD; worst mode rounds of sampling and PGD (at
    most 40% of the budget, until two rounds in a row find nothing better), then, where that found a
    violation, the neighbourhood MILPs (``polish``) to improve it."""
    budget = options.search.attack_time_s
    if options.search.time_limit_s is not None:
        budget = min(budget, 0.25 * options.search.time_limit_s)
    if not budget > 0.0:
        return None
    lower, upper = problem.lower, problem.upper
    progress = options.execution.progress

    def improved(violation: float) -> None:
        if progress is not None and violation > 0.0:  # a float64-confirmed violation, as Progress reports
            progress(Progress(condition, time.perf_counter() - started, None, violation, 0))

    if options.claim.mode == "prove":  # one round: a certificate that holds should not pay for the search
        return attack(problem, condition, lower, upper, budget, stop_at_violation=True, rounds=1,
                      on_improve=improved)
    found = attack(problem, condition, lower, upper, 0.4 * budget, patience=2, on_improve=improved)
    if not found.violation > 0.0:  # nothing to improve: the MILPs decide
        return found
    return polish(problem, condition, found, lower, upper, budget - (time.perf_counter() - started), improved)


def verify_condition(problem: Problem, condition: Condition, options: VerifyOptions,
                     units: Units | None = None, eps1_proven: float | None = None) -> ConditionResult:
    """Verify one condition on the problem's region (see the module doc for the verdict rules).

    The MILPs are solved in the units ``units`` (default ``verifier.compiled.scaling.normalised``: box and V of
    size about 1; given units must be exact for ``problem``); the result is in the problem's own units.
    ``eps1_proven``: the eps1 that positivity was proven with in this run, which lets a verified decrease
    state its claim as a rate (``verifier.claims.proven``).
    """
    started = time.perf_counter()
    original = problem
    if units is None:
        units, problem = normalised(original)
    else:
        problem = normalise(original, units)
    if options.execution.progress is not None and units.v_scale != 1.0:
        options = options.replace(progress=_in_v_units(options.execution.progress, units.v_scale))
    claim, search, execution = options.claim, options.search, options.execution
    found = _attack(problem, condition, options, started)
    if claim.mode == "prove" and found is not None and found.violation > 0.0:
        return _in_units(original, condition, units, ConditionResult(
            status=Status.VIOLATED, max_violation=found.violation, counterexample=[float(v) for v in found.point],
            mode=claim.mode, tolerance=claim.tolerance, solve_time_s=time.perf_counter() - started,
            subproblems=0, bounds=options.encoding.bounds,
            message=(f"a counterexample found by the attack (sampling + projected gradient, {found.evaluations} "
                     f"evaluations in {found.time_s:.2f} s); no MILP solved"),
        ), None)
    deadline = None if search.time_limit_s is None else started + search.time_limit_s
    plan = plan_split(problem, condition, options.encoding.bounds, search.split != "none", deadline)
    tolerance = claim_tolerance(original, condition, options, units, plan.scale, eps1_proven)
    level_tol = max(min(claim.tolerance, 0.5 * claim.max_eps_loss * original.eps2), MIN_TOLERANCE)
    if tolerance < claim.tolerance:
        options = options.replace(tolerance=tolerance)
        claim = options.claim
    workers = execution.worker_count
    cap = rate_cap(original, condition, options, units, plan.scale, None)
    if condition == "positivity" and plan.kind == "faces" and cap is not None and 0.0 < cap < MIN_TOLERANCE:
        result, delta = positivity_result(problem, options, started)
        result = _in_units(original, condition, units, result, None)
        if result.status is Status.VERIFIED and delta is not None:
            delta = math.nextafter(delta * units.v_scale / units.x_scale, math.inf) if delta > 0.0 else 0.0
            result = result.model_copy(update={"proven": block_box_claim(original, delta, result.upper_bound or 0.0)})
        return result
    if needs_level_set(original, condition, options, units, plan, eps1_proven):
        assert eps1_proven is not None
        return _level_set(original, problem, units, plan, options, eps1_proven, level_tol, found, started, workers)
    tasks = plan_tasks(plan)  # the largest boxes first: they hold the hardest sub-problems
    race_note = ""
    reporter = ProgressReporter(condition, started, execution.progress)
    if execution.ray_address is not None:
        shared = Driver(problem, condition, options, started, reporter, found)
        run_ray(shared, tasks, execution.ray_address)
    elif search.split == "auto" and plan.kind in ("faces", "slabs") and workers > 1:
        lower, upper = problem.lower, problem.upper
        shared, winner = race(problem, condition, options, started, tasks, BoxTask(lower, upper), workers,
                               reporter, found)
        outcome = "finished first" if conclusive(shared) else "had the tighter bound"
        race_note = f"; raced the whole box against the {plan.kind}: {winner} {outcome}"
        if winner == "whole box":
            plan = SplitPlan([(lower, upper)], "whole", plan.scale, plan.reason)
    else:
        shared = Driver(problem, condition, options, started, reporter, found)
        run_threads(shared, tasks, workers)
    if found is not None and found.point is not None:
        by = "the attack" if shared.best_point is found.point else "the MILP"
        race_note += (f"; attack: best {found.violation * units.v_scale:.6g} in {found.time_s:.2f} s "
                      f"({found.evaluations} evaluations), best point from {by}")
    result = _result(shared, plan, race_note, time.perf_counter() - started, units.v_scale)
    return _in_units(original, condition, units, result, (plan.scale, eps1_proven))


def _result(shared: Driver, plan: SplitPlan, race_note: str, elapsed: float, v_scale: float) -> ConditionResult:
    """The verdict of one condition from its driver (see the module doc for the rules), in the units the
    driver solved in (``v_scale``: V's unit there, for the message)."""
    options = shared.options
    claim, search = options.claim, options.search
    tol = claim.tolerance
    point = None if shared.best_point is None else [float(v) for v in shared.best_point]
    value = None if shared.best_point is None else float(shared.best_violation)
    violated = value is not None and value > 0.0
    upper = max(shared.bounds) if shared.bounds else None
    upper = None if upper is None or not np.isfinite(upper) else float(upper)
    common = dict(
        mode=claim.mode, tolerance=tol, binaries=shared.binaries, nodes=shared.nodes,
        subproblems=shared.solved, bounds=options.encoding.bounds, solve_time_s=elapsed, max_violation=value,
        upper_bound=upper, counterexample=point if violated else None, worst_point=None if violated else point,
    )
    split_note = f"{plan.kind}: {plan.reason}{race_note}"
    if shared.splits:
        split_note += f"; {shared.splits} sub-boxes split in halves after {search.split_after_s:g} s each"
    if violated:
        worst = claim.mode == "worst" and all(shared.proven)
        msg = "worst case (proven)" if worst else "a counterexample (not proven worst)"
        return ConditionResult(status=Status.VIOLATED, message=f"{msg}; {split_note}", **common)
    if all(shared.proven) and upper is not None and upper <= tol:
        return ConditionResult(
            status=Status.VERIFIED,
            message=(
                f"proven max violation <= {tol:g} x V's scale {v_scale:g} (HiGHS mip_abs_gap "
                f"{MIP_ABS_GAP:g}, feasibility tolerance {MIP_FEASIBILITY_TOL:g}, in units where the box and V "
                f"are about 1); {split_note}"
            ),
            **common,
        )
    notes = list(dict.fromkeys(shared.notes))
    ran_out = "time_limit" if shared.out_of_time() or "time limit reached" in notes else None
    if ran_out:
        notes = [n for n in notes if n != "time limit reached"]
        bound = "no bound" if upper is None else f"best valid bound {upper * v_scale:.3g}"  # V's units
        notes.insert(0, f"time limit of {search.time_limit_s:g} s reached ({bound}, {shared.solved} "
                        f"sub-problems solved)")
    text = "; ".join(notes) or "not proven"
    return ConditionResult(status=Status.UNKNOWN, message=f"{text}; {split_note}", ran_out=ran_out, **common)




def _level_set(original: Problem, problem: Problem, units: Units, plan: SplitPlan, options: VerifyOptions,
               eps1_proven: float, rel_tol: float, found: AttackResult | None, started: float,
               workers: int) -> ConditionResult:
    """The decrease by the level-set plan (``verifier.strategies.level_set.level_set_result``) on the hole
    ``plan.scale *
    region``, and, where ``plan.scale < 1``, by today's plan on ``plan.boxes`` (the slabs, or the whole box
    where the hole is too small for slabs to pay), which cover the region outside the hole's interior."""
    reporter = ProgressReporter("decrease", started, options.execution.progress)
    outside = Driver(problem, "decrease", options, started, reporter, found)
    if plan.scale < 1.0:
        run_threads(outside, plan_tasks(plan), workers)
    result, claim_args = level_set_result(original, problem, units.x_scale, units.v_scale, plan, options,
                                          eps1_proven, rel_tol, outside, started)
    result = _in_units(original, "decrease", units, result, None)
    if result.status is Status.VERIFIED and claim_args is not None:
        result = result.model_copy(update={"proven": level_set_claim(*claim_args, result.upper_bound or 0.0)})
    return result


def _in_v_units(progress: ProgressCallback, v_scale: float) -> ProgressCallback:
    """``progress`` fed with bounds and violations in V's own units (the solver works in V / v_scale)."""

    def scale(v: float | None) -> float | None:
        return None if v is None else v * v_scale

    def report(p: Progress) -> None:
        progress(dataclasses.replace(p, best_bound=scale(p.best_bound), best_violation=scale(p.best_violation)))

    return report


def _in_units(problem: Problem, condition: Condition, units: Units, result: ConditionResult,
              claim_inputs: tuple[float, float | None] | None) -> ConditionResult:
    """``result`` (in the normalised units) in ``problem``'s own units, the point re-evaluated in float64
    on ``problem`` itself, and for a verified result the claim it proves (``verifier.claims.proven``)."""
    c, s = units.x_scale, units.v_scale
    update: dict = {"tolerance": result.tolerance * s, "scale": s}
    if result.counterexample is not None:
        x = np.asarray(result.counterexample) * c
        update["counterexample"] = [float(v) for v in x]
        update["max_violation"] = float(problem.violation(condition, x)[0])
        if result.status is Status.VIOLATED and not update["max_violation"] > 0.0:  # never, if the units are exact
            update["status"] = Status.UNKNOWN
            update["message"] = "the counterexample did not survive the re-check in the certificate's units; " + (
                result.message)
    if result.worst_point is not None:
        x = np.asarray(result.worst_point) * c
        value = float(problem.violation(condition, x)[0])
        update["max_violation"] = value
        if value > 0.0:  # never, if the units are exact: a float64-confirmed violation refutes the claim
            update.update(status=Status.VIOLATED, counterexample=[float(v) for v in x], worst_point=None,
                          message="a point re-evaluated in the certificate's units violates the claim; "
                          + result.message)
        else:
            update["worst_point"] = [float(v) for v in x]
    if result.upper_bound is not None:
        update["upper_bound"] = result.upper_bound * s
    verified = update.get("status", result.status) is Status.VERIFIED
    if verified and update.get("upper_bound") is not None and claim_inputs is not None:
        ub = update["upper_bound"]
        if condition == "positivity":
            update["proven"] = positivity_claim(problem, ub)
        else:
            update["proven"] = decrease_claim(problem, ub, *claim_inputs)
    return result.model_copy(update=update)
