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

from verifier.claims.guarantee import guarantee
from verifier.claims.stage import settle
from verifier.compiled.disturbance import from_certificate
from verifier.compiled.problem import Problem
from verifier.compiled.separable_problem import SeparableProblem, expand
from verifier.model.certificate import Certificate, SeparableLyapunov
from verifier.options import VerifyOptions
from verifier.report_words import in_own_words
from verifier.results import VerificationReport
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


def _verify(cert: Certificate | Problem, options: VerifyOptions) -> VerificationReport:
    strategy = options.search.strategy
    if isinstance(cert, Certificate) and isinstance(cert.lyapunov, SeparableLyapunov):
        if strategy != "monolithic":
            sp = SeparableProblem.from_certificate(cert)
            outcome = verify_compositional(sp, options)
            report = settle(sp, {"positivity": sp.eps1, "decrease": sp.eps2}, options, outcome.results,
                            outcome.region, "compositional")
            dist, safety = from_certificate(cert)
            return report.model_copy(update={"guarantee": guarantee(
                report, sp.lower, sp.dt, dist, safety, None, options, sp.controller, sp.upper)})
        if cert.system.leader_accel_max:  # type: ignore[union-attr]
            raise ValueError("--strategy monolithic on a separable V under the leader's motion (leader_accel_max) "
                             "needs the sublevel claim of an expanded V; the compositional strategy proves the robust "
                             "claim")
        cert = expand(cert)
    elif strategy == "compositional":
        raise ValueError("--strategy compositional needs a separable V (lyapunov.kind: separable)")
    problem = cert if isinstance(cert, Problem) else Problem.from_certificate(cert)
    results, roa = prove_monolithic(problem, options)
    report = settle(problem, {"positivity": problem.eps1, "decrease": problem.eps2}, options, results, roa)
    dt = float(problem.A[0, 1]) if problem.system.startswith("platoon") else None  # A = [[1, dt], [0, 1]] blocks
    return report.model_copy(update={"guarantee": guarantee(
        report, problem.lower, dt, problem.disturbance, problem.safety, problem, options, problem.controller,
        problem.upper)})
