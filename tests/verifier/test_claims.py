"""The claims a verified bound proves (``verifier.claims.proven``), checked against sampling and closed forms.

Each derived statement is a theorem given its bound: fed the *true* worst violation of a violated
certificate as the bound, the statement must hold at every sampled point (and be nearly tight)."""

from __future__ import annotations

import numpy as np
import pytest

from verifier.claims.proven import decrease_claim, positivity_claim, smallest_nonzero_bound
from verifier.compiled.problem import Problem
from verifier.model.known_cases import platoon_case
from verifier.options import VerifyOptions
from verifier.results import Status
from verifier.verify import verify_certificate

from .factories import random_certificate

SAMPLES = 20000


def _samples(problem, rng, k=SAMPLES):
    lo, hi = problem.lower, problem.upper
    X = rng.uniform(lo, hi, size=(k, lo.shape[0]))
    # and points on the faces, where the derived bounds are tightest
    F = rng.uniform(lo, hi, size=(k, lo.shape[0]))
    j = rng.integers(0, lo.shape[0], k)
    F[np.arange(k), j] = np.where(rng.random(k) < 0.5, lo[j], hi[j])
    return np.vstack([X, F])


@pytest.mark.parametrize("vehicles", [1, 2])
def test_positivity_rate_from_the_true_worst_holds_at_samples(vehicles, rng):
    case = platoon_case(vehicles, holds=False)
    cert = case.certificate
    worst = verify_certificate(cert, VerifyOptions.of(conditions=("positivity",), mode="worst", time_limit_s=60))
    ub = worst.conditions["positivity"].max_violation
    assert ub > 0
    problem = Problem.from_certificate(cert)
    claim = positivity_claim(problem, ub)
    assert claim.eps is not None and claim.delta == pytest.approx(ub / smallest_nonzero_bound(problem))
    X = _samples(problem, rng)
    assert np.all(problem.V(X) >= claim.eps * np.abs(X).sum(axis=1) - 1e-12)
    # and no better rate is true: the closed-form limit 1 / ||T^-1||_1 is below eps1, the claim below that
    assert claim.eps <= case.positivity_limit + 1e-12


@pytest.mark.slow
@pytest.mark.parametrize("vehicles", [1, 2])
def test_decrease_rate_from_the_true_worst_holds_at_samples(vehicles, rng):
    """Positivity holds with eps1 (as in the just-verified case), decrease is fed its true worst."""
    case = platoon_case(vehicles, holds=False)
    cert = case.certificate.model_copy(update={"eps1": 0.5 * case.positivity_limit})
    worst = verify_certificate(cert, VerifyOptions.of(conditions=("decrease",), mode="worst", time_limit_s=60))
    ub = worst.conditions["decrease"].max_violation
    assert ub > 0
    problem = Problem.from_certificate(cert)
    claim = decrease_claim(problem, ub, 1.0, cert.eps1)
    assert claim.eps is not None and claim.eps < cert.eps2
    X = _samples(problem, rng)
    V, Vn = problem.V(X), problem.V(problem.f(X))
    assert np.all(Vn <= (1.0 - claim.eps) * V + 1e-12)
    # the closed-form rate ||T M T^-1||_1 = 1 - eps2_true: the derived eps2 is no better than the truth
    assert claim.eps <= 1.0 - case.decrease_rate + 1e-12


def test_additive_claims_for_v_with_biases(rng):
    problem = Problem.from_certificate(random_certificate(5, v_bias=True))
    for condition, fn in (("positivity", positivity_claim), ("decrease", decrease_claim)):
        X = _samples(problem, rng)
        ub = float(problem.violation(condition, X).max())
        claim = fn(problem, ub) if condition == "positivity" else fn(problem, ub, 1.0, 0.01)
        assert claim.eps is None and "V has biases" in claim.statement and claim.slack == max(ub, 0.0)


def test_decrease_needs_positivity_for_a_rate():
    cert = Problem.from_certificate(platoon_case(1, holds=True).certificate)
    claim = decrease_claim(cert, 1e-6, 1.0, None)
    assert claim.eps is None and "positivity" in claim.statement
    assert decrease_claim(cert, 1e-6, 0.0, 0.01).eps is None  # no homogeneous hole


def test_zero_bound_is_the_claim_as_stated():
    cert = Problem.from_certificate(platoon_case(1, holds=True).certificate)
    assert positivity_claim(cert, -0.3).as_stated and positivity_claim(cert, -0.3).eps == cert.eps1
    assert decrease_claim(cert, 0.0, 0.0, None).eps == cert.eps2


def test_verified_report_states_its_claim():
    case = platoon_case(2, holds=True)
    report = verify_certificate(case.certificate, VerifyOptions.of(time_limit_s=60))
    assert report.verified
    pos, dec = report.conditions["positivity"].proven, report.conditions["decrease"].proven
    assert pos is not None and dec is not None
    assert pos.slack == report.conditions["positivity"].upper_bound
    # the claims are within 1% (positivity) and 5% (decrease) of the certificate's
    assert 0 < case.certificate.eps1 - pos.eps <= 1e-2 * case.certificate.eps1
    assert 0 < case.certificate.eps2 - dec.eps < 0.05 * case.certificate.eps2
    # and true: the closed forms say positivity holds up to 1/||T^-1||_1, decrease up to 1 - rate
    assert pos.eps <= case.positivity_limit and dec.eps <= 1.0 - case.decrease_rate
    for r in report.conditions.values():
        assert r.status is Status.VERIFIED and r.proven.statement in report.model_dump_json()
