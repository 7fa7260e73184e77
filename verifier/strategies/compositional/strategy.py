"""The compositional strategy for a separable V: attack, floors, parts, counterexamples, one deadline.

Order of work (issue 19), all under one deadline (``options.search.time_limit_s`` for the whole request):

1. the attack on V in R^2N for every requested condition (``verifier.strategies.compositional.verdict.from_attack``):
   a float64 violation beyond round-off (``verifier.compiled.roundoff``) is ``violated`` at once, no MILP solved;
2. the floors the rates rest on (``verifier.strategies.compositional.floors``): the homogeneous hole of the closed
   loop and a proven lower bound of W (and h) on the faces of each distinct vehicle box;
3. each part's tolerance, what the claim can absorb (``verifier.strategies.compositional.proof``);
4. the parts the compiled problem planned (``SeparableProblem.parts``), solved by
   ``verifier.strategies.compositional.milps`` in ``workers`` threads, each in its own units;
5. per condition a ``ConditionResult`` (``verifier.strategies.compositional.verdict``), with its ``proven`` claim
   where verified, or a real counterexample where parts failed
   (``verifier.strategies.compositional.counterexample``);
6. where both hold, the region of attraction and its start set (``verifier.strategies.compositional.region``);
7. where the certificate declares the leader's bound a_max, the robust claim on ``{V <= rho}``
   (``verifier.strategies.compositional.robust``: one leader MILP in (z, a_0)), ``robust_invariance`` and
   ``robust_level``.

The shared claim stage (``verifier.claims.stage``) then applies the same rules to the results as to a
monolithic one.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from verifier.compiled.separable_problem import SeparableProblem
from verifier.options import CONDITIONS, VerifyOptions
from verifier.results import ConditionResult, RegionOfAttraction, Status
from verifier.strategies.compositional.floors import measure_floors
from verifier.strategies.compositional.milps import solve_parts
from verifier.strategies.compositional.proof import Floors, tolerances
from verifier.strategies.compositional.region import certified_region
from verifier.strategies.compositional.robust import robust_results
from verifier.strategies.compositional.verdict import condition_result, from_attack

WANTED: dict[str, tuple[str, ...]] = {"positivity": ("positivity",), "decrease": ("pair", "supply")}
"""The kinds of part each condition needs (``verifier.strategies.compositional.milps``'s theorem)."""


@dataclass(frozen=True)
class CompositionalOutcome:
    """What the strategy produced: per condition a result (``proven`` set where verified), the region of
    attraction the floors give (None where not computed), and notes for the report."""

    results: dict[str, ConditionResult]
    region: RegionOfAttraction | None
    floors: Floors | None


def verify_compositional(problem: SeparableProblem, options: VerifyOptions) -> CompositionalOutcome:
    """The compositional strategy (module doc) on a compiled problem, under one deadline."""
    started = time.perf_counter()
    limit = options.search.time_limit_s
    deadline = None if limit is None else started + limit
    conditions = sorted(options.claim.conditions, key=CONDITIONS.index)
    out: dict[str, ConditionResult] = {}
    for condition in conditions:
        found = from_attack(problem, condition, options, started)
        if found is not None:
            out[condition] = found
    open_conditions = [c for c in conditions if c not in out]
    floors = h_floors = None
    if open_conditions:
        floors, h_floors = measure_floors(problem, open_conditions, options, deadline)
    planned = list(problem.parts)
    tols = tolerances(problem, planned, options, floors)
    todo = [k for k, p in enumerate(planned) if any(p.kind in WANTED[c] for c in open_conditions)]
    solved = solve_parts(problem, todo, tols.values, floors, h_floors, options, deadline)
    for condition in open_conditions:
        idx = [k for k in todo if planned[k].kind in WANTED[condition]]
        out[condition] = condition_result(problem, condition, [planned[k] for k in idx], [solved[k] for k in idx],
                                          tols, floors, options, started, deadline)
    region = None
    if floors is not None and all(r.status is Status.VERIFIED for r in out.values()) and (
            set(conditions) == {"positivity", "decrease"}):
        region = certified_region(problem, floors, options, deadline)
    final = {c: out[c] for c in options.claim.conditions}
    if problem.leader_accel_max > 0.0 and set(conditions) == {"positivity", "decrease"}:
        final.update(robust_results(problem, problem.leader_accel_max, out, region, options, deadline))
    return CompositionalOutcome(final, region, floors)
