"""The verifier's entry point: a certificate in, a typed ``VerificationReport`` out.

``verify_certificate`` compiles the certificate once, chooses a strategy and runs it; every strategy
returns per condition its bounds, points and a provisional ``proven`` claim, and the one claim stage
(``verifier.claims.stage.settle``) turns them into the report; ``verifier.claims.guarantee`` adds what it
guarantees and assumes.  The strategies are peers:

* monolithic (``verifier.strategies.monolithic``): the face/slab plans, the level-set and block-box plans
  (``verifier.strategies.level_set``, ``verifier.strategies.block_box``), on a ``verifier.compiled.problem.Problem``;
* compositional (``verifier.strategies.compositional.strategy``): a separable V's small MILPs, on a
  ``verifier.compiled.separable_problem.SeparableProblem``.
"""

from __future__ import annotations

import dataclasses
import time

from verifier.claims.guarantee import guarantee
from verifier.claims.robust_polytope import PolytopeCheck, polytope_summary
from verifier.claims.robust_polytope_proof import polytope_results
from verifier.claims.robust_set import ROBUST_SET_CONDITIONS, RobustSetCheck
from verifier.claims.robust_set_proof import robust_set_results, summary
from verifier.claims.stage import settle
from verifier.compiled.disturbance import from_certificate
from verifier.compiled.problem import Problem
from verifier.compiled.separable_problem import SeparableProblem, expand
from verifier.model.certificate import Certificate, SeparableLyapunov
from verifier.options import VerifyOptions
from verifier.report_words import in_own_words
from verifier.results import ConditionResult, RobustSetGuarantee, Status, VerificationReport
from verifier.strategies.compositional.strategy import verify_compositional
from verifier.strategies.monolithic import prove_monolithic


def verify_certificate(cert: Certificate | Problem, options: VerifyOptions | None = None) -> VerificationReport:
    """Verify the requested conditions of ``cert`` (compiled once); see ``verifier.options`` for the knobs.

    A separable V is proven compositionally unless ``options.search.strategy`` is ``monolithic``, which
    expands it into one network first; ``compositional`` for a network V raises ``ValueError``.  The start set
    and the time bound are then written in the system's words (``verifier.report_words``; a ``Problem``
    keeps the strategies' plain words).
    """
    report = _verify(cert, options or VerifyOptions())
    return in_own_words(report, cert) if isinstance(cert, Certificate) else report


CompiledRobustSet = RobustSetCheck | PolytopeCheck
"""The certificate's ``robust_set`` compiled: the product set or the joint polytope."""


def _robust_check(cert: Certificate | Problem) -> CompiledRobustSet | None:
    """The compiled ``robust_set`` of either kind, None without one."""
    if not isinstance(cert, Certificate):
        return None
    product = RobustSetCheck.from_certificate(cert)
    return product if product is not None else PolytopeCheck.from_certificate(cert)


def _with_robust_set(check: CompiledRobustSet | None, results: dict[str, ConditionResult], options: VerifyOptions,
                     started: float) -> dict[str, ConditionResult]:
    """``results`` and, where the certificate declares a ``robust_set`` and both conditions were asked for, its
    claim's two conditions (``verifier.claims.robust_set``, ``verifier.claims.robust_polytope``), under the
    request's time limit."""
    if check is None or set(options.claim.conditions) != {"positivity", "decrease"}:
        return results
    limit = options.search.time_limit_s
    deadline = None if limit is None else started + limit
    if isinstance(check, PolytopeCheck):
        return {**results, **polytope_results(check, options, deadline)}
    return {**results, **robust_set_results(check, options, deadline)}


def _robust_summary(check: CompiledRobustSet | None, report: VerificationReport, headway: float | None
                    ) -> RobustSetGuarantee | None:
    """The robust set in metres (``verifier.claims.robust_set_proof.summary``,
    ``verifier.claims.robust_polytope.polytope_summary``), None without one."""
    if check is None:
        return None
    proven = all(c in report.conditions and report.conditions[c].status is Status.VERIFIED
                 for c in ROBUST_SET_CONDITIONS)
    if isinstance(check, PolytopeCheck):
        return polytope_summary(check, proven, headway)
    return summary(check, proven, headway)


def _verify(cert: Certificate | Problem, options: VerifyOptions) -> VerificationReport:
    strategy = options.search.strategy
    started = time.perf_counter()
    check = _robust_check(cert)
    if isinstance(cert, Certificate) and isinstance(cert.lyapunov, SeparableLyapunov):
        if strategy != "monolithic":
            sp = SeparableProblem.from_certificate(cert)
            if check is not None:  # the product set replaces the robust claim on {V <= rho}
                sp = dataclasses.replace(sp, leader_accel_max=0.0)
            outcome = verify_compositional(sp, options)
            results = _with_robust_set(check, outcome.results, options, started)
            report = settle(sp, {"positivity": sp.eps1, "decrease": sp.eps2}, options, results,
                            outcome.region, "compositional", check)
            dist, safety = from_certificate(cert)
            robust = _robust_summary(check, report, None if safety is None else safety.headway)
            return report.model_copy(update={"guarantee": guarantee(
                report, sp.lower, sp.dt, dist, safety, None, options, sp.controller, sp.upper, robust)})
        if cert.system.leader_accel_max and check is None:  # type: ignore[union-attr]
            raise ValueError("--strategy monolithic on a separable V under the leader's motion (leader_accel_max) "
                             "needs the sublevel claim of an expanded V; the compositional strategy proves the robust "
                             "claim")
        cert = expand(cert)
    elif strategy == "compositional":
        raise ValueError("--strategy compositional needs a separable V (lyapunov.kind: separable)")
    problem = cert if isinstance(cert, Problem) else Problem.from_certificate(cert)
    results, roa = prove_monolithic(problem, options)
    results = _with_robust_set(check, results, options, started)
    report = settle(problem, {"positivity": problem.eps1, "decrease": problem.eps2}, options, results, roa,
                    robust_set=check)
    dt = float(problem.A[0, 1]) if problem.system.startswith("platoon") else None  # A = [[1, dt], [0, 1]] blocks
    safety = problem.safety
    robust = _robust_summary(check, report, None if safety is None else safety.headway)
    return report.model_copy(update={"guarantee": guarantee(
        report, problem.lower, dt, problem.disturbance, safety, problem, options, problem.controller,
        problem.upper, robust)})
