"""Cases with a closed-form answer: just-verified and just-violated, platoon and linear, every mode."""

from __future__ import annotations

import numpy as np
import pytest

from verifier.model.known_cases import induced_l1, platoon_case, scalar_case
from verifier.options import VerifyOptions
from verifier.results import Status
from verifier.verify import verify_certificate

SETTINGS = [
    dict(mode="prove", split="auto", bounds="lp"),
    dict(mode="worst", split="auto", bounds="lp"),
    dict(mode="prove", split="faces", bounds="lp", workers=1),
    dict(mode="worst", split="faces", bounds="symbolic"),
    dict(mode="prove", split="none", bounds="ibp"),
    dict(mode="worst", split="none", bounds="ibp", cutoff=False, reductions=False),
]


@pytest.mark.slow
@pytest.mark.parametrize("vehicles", [1, 2])
@pytest.mark.parametrize("holds", [True, False])
@pytest.mark.parametrize("settings", SETTINGS, ids=lambda s: "-".join(map(str, s.values())))
def test_platoon_l1_case(vehicles, holds, settings):
    case = platoon_case(vehicles, holds)
    report = verify_certificate(case.certificate, VerifyOptions.of(time_limit_s=120, **settings))
    for name, res in report.conditions.items():
        assert res.status is (Status.VERIFIED if case.expected[name] else Status.VIOLATED), (name, res)
        if res.status is Status.VIOLATED:
            assert res.max_violation > 0 and len(res.counterexample) == 2 * vehicles
        else:
            assert res.upper_bound <= res.tolerance
    assert report.verified is holds


def test_platoon_l1_case_closed_form_by_forward_pass():
    """The closed form itself: along the worst column of T M T^-1, V(f(x)) / V(x) is the rate."""
    from verifier.compiled.problem import Problem
    from verifier.model.known_cases import platoon_closed_loop, platoon_lyapunov_transform

    ok, bad = platoon_case(2, True), platoon_case(2, False)
    assert 1 - ok.certificate.eps2 > ok.decrease_rate > 1 - bad.certificate.eps2
    T = platoon_lyapunov_transform(2, 0.1)
    Tinv = np.linalg.inv(T)
    j = int(np.abs(T @ platoon_closed_loop(2, 0.1) @ Tinv).sum(axis=0).argmax())
    x = Tinv[:, j] * 0.4 / np.abs(Tinv[:, j]).max()
    problem = Problem.from_certificate(ok.certificate)
    ratio = problem.V(problem.f(x)) / problem.V(x)
    assert ratio[0] == pytest.approx(ok.decrease_rate, rel=1e-9)
    assert induced_l1(Tinv) == pytest.approx(1 / ok.positivity_limit)


@pytest.mark.parametrize(
    ("a", "b", "k", "eps2", "lower", "upper"),
    [(0.9, 1.0, 0.2, 0.01, -1.0, 1.0), (1.2, 1.0, -0.5, 0.05, -0.5, 2.0), (0.5, 1.0, 0.2, 0.2, -1.0, 1.0),
     (0.5, 1.0, 0.2, 0.31, -3.0, 1.0)],
)
@pytest.mark.parametrize("mode", ["prove", "worst"])
def test_scalar_linear_case_exact_value(a, b, k, eps2, lower, upper, mode):
    cert, worst = scalar_case(a, b, k, c=2.0, eps2=eps2, lower=lower, upper=upper)
    res = verify_certificate(cert, VerifyOptions.of(conditions=("decrease",), mode=mode, split="none")).conditions[
        "decrease"
    ]
    if worst > 1e-6:
        assert res.status is Status.VIOLATED
        if mode == "worst":
            assert res.max_violation == pytest.approx(worst, rel=1e-9)
            assert res.upper_bound == pytest.approx(worst, rel=1e-7)
    else:
        assert res.status is Status.VERIFIED


def test_race_reports_the_winner_and_keeps_the_verdict():
    case = platoon_case(2, True)
    res = verify_certificate(case.certificate, VerifyOptions.of(conditions=("decrease",), workers=2)).conditions[
        "decrease"
    ]
    assert res.status is Status.VERIFIED and "finished first" in res.message
