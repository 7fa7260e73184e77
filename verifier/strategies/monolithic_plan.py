"""Which plan and tolerance the monolithic strategy gives a condition (issue 19's claim rules).

A verified bound becomes a rate (``verifier.claims.proven``) only if the MILPs are asked for a bound the claim
can absorb: ``claim_tolerance`` caps the tolerance so that the proven eps stays within ``max_eps_loss``
of the stated one.  Where that cap falls below HiGHS's resolution (``MIN_TOLERANCE``) the face/slab plan
cannot keep it, and ``needs_level_set`` sends the decrease to the level-set plan (``verifier.strategies.level_set``);
``rate_cap`` is the shared number.
"""

from __future__ import annotations

from verifier.claims.proven import MIN_TOLERANCE, smallest_nonzero_bound
from verifier.compiled.problem import Problem
from verifier.compiled.scaling import Units
from verifier.encoding.splitting import SplitPlan
from verifier.kinds import Condition
from verifier.options import VerifyOptions


def rate_cap(original: Problem, condition: Condition, options: VerifyOptions, units: Units, hole_scale: float,
              eps1_proven: float | None) -> float | None:
    """The tolerance (normalised units) that keeps the derived rate within half of ``max_eps_loss`` of the
    stated eps (see ``claim_tolerance``); None where no rate can be derived."""
    r = smallest_nonzero_bound(original)
    if original.lyapunov.has_bias or not r > 0.0:
        return None
    loss = 0.5 * options.claim.max_eps_loss  # half: the claim's rounding (verifier.claims.proven) stays inside
    if condition == "positivity":
        return loss * original.eps1 * r / units.v_scale
    if eps1_proven is not None and eps1_proven > 0.0 and hole_scale > 0.0:
        return loss * original.eps2 * hole_scale * eps1_proven * r / units.v_scale
    return None


def needs_level_set(original: Problem, condition: Condition, options: VerifyOptions, units: Units,
                     plan: SplitPlan, eps1_proven: float | None) -> bool:
    """The decrease on a homogeneous hole whose rate cap falls below ``MIN_TOLERANCE``: the face/slab plan
    could not keep the proven eps2 within ``max_eps_loss``, the level-set plan (``verifier.strategies.level_set``)
    can."""
    if condition != "decrease" or not plan.scale > 0.0 or not original.eps2 > 0.0:
        return False
    cap = rate_cap(original, condition, options, units, plan.scale, eps1_proven)
    return cap is not None and cap < MIN_TOLERANCE


def claim_tolerance(original: Problem, condition: Condition, options: VerifyOptions, units: Units,
                     hole_scale: float, eps1_proven: float | None) -> float:
    """The tolerance (normalised units) that keeps a verified claim within ``max_eps_loss`` of the stated one.

    ``verifier.claims.proven`` turns a proven bound ``ub`` into eps lowered by ``ub / r`` (positivity) or
    ``ub / (hole_scale eps1' r)`` (decrease); asking the MILP for ``ub <= max_eps_loss eps1 r / 2`` (resp.
    ``max_eps_loss eps2 hole_scale eps1' r / 2``) makes that loss at most half of ``max_eps_loss eps``.
    The result is the smaller of this and ``options.claim.tolerance``, never below ``MIN_TOLERANCE``;
    where no rate can be derived the tolerance is unchanged."""
    tol = options.claim.tolerance
    cap = rate_cap(original, condition, options, units, hole_scale, eps1_proven)
    return tol if cap is None else min(tol, max(cap, MIN_TOLERANCE))
