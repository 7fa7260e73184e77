"""The one claim stage: every strategy's results become verdicts, ``proven`` claims and a region here.

A strategy (monolithic face/slab plans, the level-set plan, the compositional proof) produces, per
condition, a ``ConditionResult``: its bounds, its points, a provisional status and the claim its bound
proves (``verifier.claims.proven``, ``verifier.strategies.compositional.proof``).  ``settle`` then applies the same
rules to
all of them (issue 19), so a rule added here holds for every strategy:

1. **Round-off is not a violation.**  A ``violated`` result whose float64 violation does not exceed its
   rounding error (``verifier.compiled.roundoff.margin``) is ``unknown``.
2. **Within the claim.**  ``verified`` only where the proven eps is positive and at least ``(1 -
   max_eps_loss)`` times the stated one (``within_claim``); an additive-only claim keeps its verdict only
   where positivity holds in the same run.
3. **A region of attraction only from what was proven:** both conditions verified and the decrease
   proven as a rate (as stated, or with a lowered eps2 > 0).  An additive slack ``V(f) <= (1 - eps2) V +
   slack`` implies neither invariance of a small level set nor convergence to 0, so no region is
   reported then, and ``region_note`` says why.
4. **The box claim's region needs the origin strictly inside the box** (every ``lower < 0 < upper``,
   ``verifier.encoding.splitting.origin_off_interior``).  rho is the minimum of V over the faces at non-zero
   bounds, and ``{V <= rho}`` lies in the box by the star-shape argument: a point outside has a boundary
   point ``t x``, t < 1, with ``V = t V(x) < rho``.  Where the origin lies on a face, that boundary point
   can be the origin itself (V = 0), so nothing keeps the set in the box (issue 29): no region, s* or
   allowance then, for every strategy.  The sublevel claim proves invariance of ``{x in box : V(x) <= rho}``
   directly and keeps its region.
"""

from __future__ import annotations

import numpy as np

from verifier.claims.robust import ROBUST_CONDITIONS, robust_margin
from verifier.claims.robust_set import ROBUST_SET_CONDITIONS, RobustCheck, robust_set_beyond_roundoff
from verifier.compiled.problem import Problem
from verifier.compiled.roundoff import Evaluated, margin
from verifier.encoding.splitting import origin_off_interior
from verifier.options import CONDITIONS, Condition, VerifyOptions
from verifier.results import ConditionResult, RegionOfAttraction, Status, VerificationReport


def beyond_roundoff(problem: Problem | Evaluated, condition: Condition, result: ConditionResult) -> ConditionResult:
    """Rule 1: a violated result stays violated only if its float64 violation exceeds the rounding error."""
    if result.status is not Status.VIOLATED or result.counterexample is None or result.max_violation is None:
        return result
    x = np.asarray(result.counterexample, dtype=np.float64)
    return unless_roundoff(result, float(margin(problem, condition, x[None, :])[0]))


def robust_beyond_roundoff(problem: Problem, condition: str, result: ConditionResult) -> ConditionResult:
    """Rule 1 for a robust condition (``verifier.claims.robust``): the pair (x, d) and its own rounding bound."""
    if (result.status is not Status.VIOLATED or result.counterexample is None or result.disturbance is None
            or result.max_violation is None):
        return result
    x, d = np.asarray(result.counterexample), np.asarray(result.disturbance)
    return unless_roundoff(result, float(robust_margin(problem, condition, x[None, :], d[None, :])[0]))


def separable_robust_beyond_roundoff(problem: Evaluated, condition: str, result: ConditionResult,
                                     region: RegionOfAttraction | None) -> ConditionResult:
    """Rule 1 for a compositional robust condition (``verifier.strategies.compositional.robust``): the pair (x, a_0) and
    its own rounding bound at the level ``region.rho``."""
    if (result.status is not Status.VIOLATED or result.counterexample is None or result.disturbance is None
            or result.max_violation is None or region is None):
        return result
    from verifier.strategies.compositional.robust import separable_robust_margin  # its imports need this module's peers
    x = np.asarray(result.counterexample)
    return unless_roundoff(result, separable_robust_margin(problem, condition, x, result.disturbance[0],  # type: ignore[arg-type]
                                                           region.rho))


def unless_roundoff(result: ConditionResult, m: float) -> ConditionResult:
    """``result`` itself where its float64 violation exceeds the rounding error ``m``, else ``unknown``."""
    assert result.max_violation is not None
    if result.max_violation > m:
        return result
    return result.model_copy(update={
        "status": Status.UNKNOWN, "counterexample": None, "worst_point": result.counterexample,
        "message": (f"the float64 violation {result.max_violation:.3g} is within its rounding error {m:.3g}: "
                    "round-off, not a counterexample; " + result.message),
    })


def within_claim(condition: Condition, result: ConditionResult, stated: float, options: VerifyOptions,
                 additive_ok: bool = True) -> ConditionResult:
    """Rule 2: ``verified`` only where the proven claim is the stated one up to ``max_eps_loss``
    (``ClaimOptions``): a proven eps (``result.proven.eps``) that is not positive, or lower than ``(1 -
    max_eps_loss)`` times the stated eps1 / eps2 (``stated``), makes the result ``unknown``, with the claim
    that was proven in the message.  A claim proven only in additive form (no rate derivable: V with biases,
    no homogeneous hole) keeps the verdict of the tolerance rule and states its slack in ``proven``, unless
    ``additive_ok`` is False (the decrease when positivity failed in the same run: then no rate follows and
    the slack proves nothing the user claimed)."""
    proven = result.proven
    if result.status is not Status.VERIFIED or proven is None or proven.as_stated:
        return result
    if proven.eps is None:
        if additive_ok or not proven.slack > 0.0:
            return result
        why = "and positivity was not proven, so no rate follows"
    else:
        if proven.eps > 0.0 and proven.eps >= (1.0 - options.claim.max_eps_loss) * stated:
            return result
        why = f"more than max_eps_loss {options.claim.max_eps_loss:g} below the stated eps {stated:.6g}"
    return result.model_copy(update={
        "status": Status.UNKNOWN, "proven": None,
        "message": f"not proven as stated: the solver's bound {proven.slack:.3g} only proves {proven.statement}, "
                   f"{why}; " + result.message,
    })


def region_allowed(results: dict[str, ConditionResult]) -> str | None:
    """Rule 3: None where a region of attraction may be reported, else why not."""
    if not {"positivity", "decrease"} <= set(results):
        return "a region of attraction needs both conditions"
    if not all(r.status is Status.VERIFIED for r in results.values()):
        return "not every condition is verified"
    proven = results["decrease"].proven
    if proven is None:
        return "the decrease has no proven claim"
    if not proven.as_stated and (proven.eps is None or not proven.eps > 0.0):
        return (f"the decrease is proven only with an additive slack {proven.slack:.3g} (no rate): that implies "
                "neither invariance of a level set nor convergence to 0")
    return None


def _box_region_note(problem: Problem | Evaluated) -> str | None:
    """Rule 4 for the box claim (a ``Problem`` with a ``level`` is the sublevel claim, which proves its own
    invariance; a separable problem always makes the box claim)."""
    if isinstance(problem, Problem) and problem.level is not None:
        return None
    return origin_off_interior(problem.lower, problem.upper)


def _order(condition: str) -> int:
    """Positivity, decrease, then any other condition."""
    return CONDITIONS.index(condition) if condition in CONDITIONS else len(CONDITIONS)  # type: ignore[arg-type]


def settle(problem: Problem | Evaluated, eps: dict[str, float], options: VerifyOptions,
           results: dict[str, ConditionResult], region: RegionOfAttraction | None,
           strategy: str = "monolithic", robust_set: RobustCheck | None = None
           ) -> VerificationReport:
    """The verdicts of every strategy (module doc).  ``eps``: the stated eps1 / eps2 by condition;
    ``robust_set``: the certificate's product set or joint polytope, where its claim (``verifier.claims.robust_set``,
    ``verifier.claims.robust_polytope``) ran: one rule 1 for both."""
    out: dict[str, ConditionResult] = {}
    for c in sorted(results, key=_order):  # positivity first: it decides additive_ok for decrease
        if c in ROBUST_SET_CONDITIONS and robust_set is not None:  # rule 1 for (x, a_0) of the product set
            out[c] = robust_set_beyond_roundoff(robust_set, c, results[c])
            continue
        if c in ROBUST_CONDITIONS and isinstance(problem, Problem):  # rule 1 for (x, d) (verifier.claims.robust)
            out[c] = robust_beyond_roundoff(problem, c, results[c])
            continue
        # the compositional robust claim's (x, a_0) (verifier.strategies.compositional.robust)
        if c in ROBUST_CONDITIONS:
            out[c] = separable_robust_beyond_roundoff(problem, c, results[c], region)
            continue
        if c not in CONDITIONS:  # a claim's own extra condition (the sublevel claim's invariance): final as is
            out[c] = results[c]
            continue
        r = beyond_roundoff(problem, c, results[c])  # type: ignore[arg-type]
        positivity = out.get("positivity") if c == "decrease" else None
        additive_ok = positivity is None or positivity.status is Status.VERIFIED
        out[c] = within_claim(c, r, eps[c], options, additive_ok)  # type: ignore[arg-type]
    out = {c: out[c] for c in results}
    verified = all(r.status is Status.VERIFIED for r in out.values())
    note = region_allowed(out) if verified else None
    if verified and note is None:
        note = _box_region_note(problem)
    if note is not None or not verified:
        region = None
    elif region is None:
        note = "no level set of V was proven inside the box (the region does not contain 0, or a face MILP ran out)"
    return VerificationReport(verified=verified, conditions=out, region_of_attraction=region, region_note=note,
                              strategy=strategy)  # type: ignore[arg-type]
