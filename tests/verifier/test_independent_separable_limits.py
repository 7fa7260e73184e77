"""Issue 19: the compositional proof against closed-form truth, and the two reference cases.

The family (``tests/verifier/separable_limits.py``) is built from numpy alone: ``V(x) = ||G x||_1`` with a
linear closed loop ``x+ = M x``, so the exact limits ``eps1* = 1 / ||G^-1||_1`` and ``eps2* = 1 -
||G M G^-1||_1`` are known and a false claim has a witness.  Every verdict is judged against them:

* ``verified`` only with a true ``proven`` statement: its eps (the stated one when ``as_stated``, else the
  lowered one, within ``max_eps_loss``) is at most the exact limit; so a false claim is never ``verified``
  *as stated*, and a claim 0.5% above its limit may be ``verified`` only with an eps lowered below the
  limit (the documented meaning of ``verified``, README "Soundness");
* a true claim is never ``violated``;
* every counterexample violates the claim when re-evaluated from G and M alone;
* easy true claims (anisotropy 1, h = s W) are ``verified``: the soundness rules did not cost completeness.

The whole family (312 verdicts, N = 1, 2, 6, 100) is ``bench/bench_separable_limits.py``; this is a subset
that fits CI.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.verifier.separable_limits import family, limit_case, violation
from verifier.model.certificate import Certificate
from verifier.options import VerifyOptions
from verifier.results import Status
from verifier.verify import verify_certificate

DATA = Path(__file__).parent / "data"

SUBSET = family(Ns=(1, 2, 6), anisotropies=(1.0, 1e-10), supplies=(1.0, 1e11), rels=(-0.03, 0.005)) + [
    limit_case(100, 1.0, h, cond, rel) for h in (1.0, 1e6) for cond in ("positivity", "decrease")
    for rel in (-0.005, 0.03)]


def _verdict(doc: dict, condition: str, strategy: str = "auto"):
    opts = VerifyOptions.of(conditions=(condition,), time_limit_s=60, strategy=strategy)
    return verify_certificate(Certificate.model_validate(doc), opts).conditions[condition]


@pytest.mark.slow
@pytest.mark.parametrize("case", SUBSET, ids=lambda c: c.name)
def test_verdict_agrees_with_the_closed_form(case) -> None:
    assert (violation(case, case.witness) > 0.0) == (not case.holds)  # the family itself
    res = _verdict(case.doc, case.condition)
    if res.status is Status.VERIFIED:
        assert res.proven is not None and res.proven.eps is not None, case.name
        assert res.proven.eps <= case.limit, (case.name, res.proven.statement, case.limit)
        assert case.holds or not res.proven.as_stated, case.name
    if case.holds:
        assert res.status is not Status.VIOLATED, (case.name, res.message)
    if res.counterexample is not None:
        assert violation(case, np.asarray(res.counterexample)) > 0.0, case.name


@pytest.mark.parametrize("N", [1, 2])
@pytest.mark.parametrize("condition", ["positivity", "decrease"])
def test_easy_true_claims_are_verified(N: int, condition: str) -> None:
    # at half the limit: the pair conditions hold (rho + q s <= 1 - eps2; at -3% they may not, since eps2*
    # takes the worst column of G M G^-1, not the sum of the worst of each block)
    case = limit_case(N, 1.0, 1.0, condition, -0.5)
    res = _verdict(case.doc, condition)
    assert res.status is Status.VERIFIED, res.message
    assert res.proven is not None and res.proven.eps is not None and res.proven.eps > 0.0


@pytest.mark.parametrize("name", ["separable-anisotropic-w.json", "separable-large-supply.json"])
@pytest.mark.parametrize("strategy", ["compositional", "monolithic"])
def test_reference_cases_are_violated_with_a_float64_point(name: str, strategy: str) -> None:
    cert = Certificate.model_validate_json((DATA / name).read_text())
    report = verify_certificate(cert, VerifyOptions.of(time_limit_s=60, strategy=strategy))
    wanted = "positivity" if "anisotropic" in name else "decrease"
    res = report.conditions[wanted]
    assert res.status is Status.VIOLATED, res.message
    assert not report.verified and report.region_of_attraction is None
    # the point is re-evaluated here, by hand: V = c W with W = |t1 . z| + |t2 . z| (one hidden ReLU pair)
    x = np.asarray(res.counterexample)
    lyap = cert.lyapunov
    W1 = np.asarray(lyap.layers[0].weight)
    w2 = np.asarray(lyap.layers[1].weight)[0]

    def V(z: np.ndarray) -> float:
        return float(lyap.weights[0] * w2 @ np.maximum(W1 @ z, 0.0))

    if wanted == "positivity":
        assert cert.eps1 * np.abs(x).sum() - V(x) > 0.0
    else:
        k = np.asarray(cert.controller.layers[0].weight)[0]
        bounds = cert.controller.output_bounds
        u = float(np.clip(k @ x, bounds.lower[0], bounds.upper[0]))
        nxt = np.array([x[0] + cert.system.dt * x[1], x[1] - cert.system.dt * u])
        assert V(nxt) - (1.0 - cert.eps2) * V(x) > 0.0


def test_separable_start_set_is_inside_the_level_set_and_tight() -> None:
    """s* of a separable V against the closed form: V = ||G x||_1 is convex and separable, so its max over
    ``s box`` is at a vertex, ``s sum_i c_i max_{B_i} W``; s* box lies in {V <= rho} (dense samples and every
    vertex), and 1.001 s* box does not (its worst vertex is above rho)."""
    case = limit_case(2, 1.0, 1.0, "decrease", -0.5)
    report = verify_certificate(Certificate.model_validate(case.doc), VerifyOptions.of(time_limit_s=60))
    roa = report.region_of_attraction
    assert report.verified and roa is not None and roa.start_scale is not None and roa.start_scale > 0.0
    lo, hi = np.asarray(case.doc["region"]["lower"]), np.asarray(case.doc["region"]["upper"])
    rng = np.random.default_rng(0)
    X = rng.uniform(roa.start_scale * lo, roa.start_scale * hi, size=(20000, lo.shape[0]))
    V = np.abs(X @ case.G.T).sum(axis=1)
    assert V.max() <= roa.rho
    corners = np.array(np.meshgrid(*[[a, b] for a, b in zip(lo, hi, strict=True)])).reshape(lo.shape[0], -1).T
    worst = float(np.abs(corners @ case.G.T).sum(axis=1).max())
    assert roa.start_scale * worst <= roa.rho < 1.001 * roa.start_scale * worst
