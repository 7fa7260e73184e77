"""A compositional verdict per condition (issue 19): what the attack or the parts establish.

``violated`` only by a float64-checked state beyond round-off (``verifier.compiled.roundoff``): from the attack
(``from_attack``) or from failed parts (``verifier.strategies.compositional.counterexample``); ``verified`` when every
part is proven, with the claim ``verifier.strategies.compositional.proof`` derives; ``unknown`` otherwise, saying why.
"""

from __future__ import annotations

import time

from verifier.compiled.roundoff import is_violation
from verifier.compiled.separable_parts import Part
from verifier.compiled.separable_problem import SeparableProblem
from verifier.kinds import Condition
from verifier.options import VerifyOptions
from verifier.results import ConditionResult, PartResult, Status
from verifier.solvers.highs_backend import MIP_ABS_GAP
from verifier.strategies.compositional.counterexample import counterexample
from verifier.strategies.compositional.proof import Floors, Tolerances, claim_bound, decrease_rate, positivity_rate
from verifier.strategies.compositional.separable_attack import attack_separable


def from_attack(problem: SeparableProblem, condition: Condition, options: VerifyOptions, started: float
              ) -> ConditionResult | None:
    """A violated result from the attack on V in R^2N (``verifier.strategies.compositional.separable_attack``), or
    None."""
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
        **_common([], options, problem.v_scale, time.perf_counter() - started))


def _common(results: list[PartResult], options: VerifyOptions, v_scale: float, elapsed: float) -> dict:
    return dict(mode=options.claim.mode, tolerance=options.claim.tolerance * v_scale, scale=v_scale,
                binaries=sum(r.binaries for r in results), nodes=sum(r.nodes for r in results),
                subproblems=len(results), bounds=options.encoding.bounds, solve_time_s=elapsed, parts=results)


def condition_result(problem: SeparableProblem, condition: Condition, parts: list[Part], results: list[PartResult],
                      tols: Tolerances, floors: Floors | None, options: VerifyOptions, started: float,
                      deadline: float | None) -> ConditionResult:
    """The verdict of one condition from its parts: violated only by a float64-checked state beyond
    round-off; verified when every part is proven, with the claim ``verifier.strategies.compositional.proof``
    derives."""
    failed = [(p, r) for p, r in zip(parts, results, strict=True) if r.status is not Status.VERIFIED]
    if failed:
        x, v = counterexample(problem, condition, failed, options, deadline)
        names = ", ".join(r.name for _, r in failed)
        common = _common(results, options, problem.v_scale, time.perf_counter() - started)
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
    bound = claim_bound(problem, parts, results)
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
        **_common(results, options, problem.v_scale, time.perf_counter() - started))
