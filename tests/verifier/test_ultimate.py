"""The ultimate bound (verifier.claims.robust ``robust_decrease``, verifier.claims.guarantee) against closed forms
(issue 30).

The loop of tests/verifier/test_robust.py: the linear law (clamp inactive), ``V(x) = ||T x||_1``, ``G = T M T^-1``,
``c = T e``.  On the shell ``L <= V(x) <= rho`` the largest ``V(f(x, a_0)) - (1 - r) V(x)`` is the largest of
``phi(t) - (1 - r) t`` over ``t`` in ``[L, rho]``, ``phi(t) = max_{j, +-, +-a} ||+-t G_j +- c a||_1`` (the vertices
of the cross-polytope ``||w||_1 <= t`` and of the leader's interval), a convex function of t: the claim holds
exactly when it holds at ``t = L`` and ``t = rho``.  With r chosen so that ``t = rho`` holds with room, the
smallest level ``L*`` is the root of ``phi(L) = (1 - r) L`` (bisection, numbers only); then
``rho_u = max(L, phi(L))`` and U's largest spacing error is ``rho_u max_j |T^-1_0j|``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.verifier.test_robust import OPTIONS, _certificate, _closed_form
from verifier.claims.robust import ROBUST_DECREASE, ROBUST_INVARIANCE, ROBUST_LEVEL, robust_conditions
from verifier.compiled.problem import Problem
from verifier.compiled.scaling import normalised
from verifier.model.certificate import Certificate
from verifier.model.certificate_io import CertificateError, parse_certificate
from verifier.results import Status
from verifier.verify import verify_certificate

RHO = 1.0


def _phi(G: np.ndarray, c: np.ndarray, a: float, t: float) -> float:
    return max(np.abs(s * t * G[:, j] + q * c * a).sum() for j in range(G.shape[1]) for s in (-1, 1) for q in (-1, 1))


def _setting(vehicles: int) -> tuple[float, float, float, np.ndarray, np.ndarray]:
    """``(a, r, L*, G, c)``: half the robust threshold a*, a rate with room at rho, and the level threshold."""
    T, M, e, a_star = _closed_form(vehicles, RHO)
    G, c = T @ M @ np.linalg.inv(T), T @ e
    a = 0.5 * a_star
    r = 0.5 * (1.0 - _phi(G, c, a, RHO) / RHO)
    assert r > 0.0
    lo, hi = 0.0, RHO  # phi(t) - (1 - r) t: > 0 at 0 (the leader's push), < 0 at rho
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if _phi(G, c, a, mid) <= (1.0 - r) * mid else (mid, hi)
    return a, r, hi, G, c


def _with_ultimate(vehicles: int, a: float, level: float, rate: float, v_scale: float = 1.0) -> Certificate:
    doc = _certificate(vehicles, RHO, a, v_scale=v_scale).model_dump(exclude_none=True)
    doc["claim"]["ultimate"] = {"level": level * v_scale, "rate": rate}
    return Certificate.model_validate(doc)


def _robust(cert: Certificate) -> dict:
    problem = Problem.from_certificate(cert)
    units, _ = normalised(problem)
    return robust_conditions(problem, units, OPTIONS)


@pytest.mark.parametrize("vehicles", [1, 2])
@pytest.mark.parametrize("factor", [0.97, 0.99, 1.01, 1.03])
def test_robust_decrease_at_the_closed_form_level(vehicles: int, factor: float) -> None:
    a, r, L_star, _, _ = _setting(vehicles)
    cert = _with_ultimate(vehicles, a, factor * L_star, r)
    results = _robust(cert)
    assert results[ROBUST_INVARIANCE].status is Status.VERIFIED and results[ROBUST_LEVEL].status is Status.VERIFIED
    dec = results[ROBUST_DECREASE]
    if factor > 1.0:
        assert dec.status is Status.VERIFIED, dec.message
        assert dec.upper_bound is not None and dec.upper_bound < 0.0
        return
    assert dec.status is Status.VIOLATED, dec.message
    T, M, e, _ = _closed_form(vehicles, RHO)  # the counterexample by hand: x on the shell, the decrease fails
    x, d = np.asarray(dec.counterexample), np.asarray(dec.disturbance)
    assert abs(d[0]) <= a and np.all(d[1:] == 0.0)
    v = np.abs(T @ x).sum()
    assert factor * L_star <= v <= RHO
    value = np.abs(T @ (M @ x + e * d[0])).sum() - (1.0 - r) * v
    assert value > 0.0 and value == pytest.approx(dec.max_violation, rel=1e-6, abs=1e-12)


@pytest.mark.parametrize("factor", [0.97, 1.03])
def test_verdict_unchanged_when_v_and_the_levels_are_scaled(factor: float) -> None:
    a, r, L_star, _, _ = _setting(1)
    for v_scale in (3.0, 1e-3):
        dec = _robust(_with_ultimate(1, a, factor * L_star, r, v_scale))[ROBUST_DECREASE]
        assert dec.status is (Status.VERIFIED if factor > 1.0 else Status.VIOLATED), (v_scale, dec.message)


def test_the_report_gives_the_ultimate_set_in_metres_and_seconds() -> None:
    a, r, L_star, G, c = _setting(1)
    level = 1.03 * L_star
    cert = _with_ultimate(1, a, level, r)
    report = verify_certificate(cert, OPTIONS)
    assert report.verified, {k: (v.status, v.message) for k, v in report.conditions.items()}
    assert ROBUST_DECREASE in report.conditions
    u = report.guarantee.ultimate  # type: ignore[union-attr]
    assert u is not None and u.proven and u.level == level and u.rate == r
    rho_u = max(level, _phi(G, c, a, level))
    assert rho_u <= u.rho_u <= rho_u + 1e-5
    assert u.steps == math.ceil(math.log(u.rho_u / RHO) / math.log(1.0 - r))
    assert u.time_s == pytest.approx(0.1 * u.steps)
    T = _closed_form(1, RHO)[0]
    spacing = u.rho_u * np.abs(np.linalg.inv(T)[0]).max()  # max |x_1| over ||T x||_1 <= rho_u: a vertex
    assert spacing <= u.spacing_max_m[0] <= spacing + 1e-4 and -spacing - 1e-4 <= u.spacing_min_m[0] <= -spacing
    assert spacing < 0.99 * cert.region.upper[0]  # tighter than the box
    assert any(w.startswith("ultimately:") and "m" in w for w in report.guarantee.assumptions)  # type: ignore[union-attr]
    assert "ultimate" in report.json_data()["guarantee"]


def test_no_ultimate_bound_without_the_claim_or_when_violated() -> None:
    a, r, L_star, _, _ = _setting(1)
    report = verify_certificate(_certificate(1, RHO, a), OPTIONS)
    assert report.verified and report.guarantee is not None and report.guarantee.ultimate is None
    assert "ultimate" not in report.json_data()["guarantee"] and ROBUST_DECREASE not in report.conditions
    bad = verify_certificate(_with_ultimate(1, a, 0.97 * L_star, r), OPTIONS)
    assert not bad.verified and bad.conditions[ROBUST_DECREASE].status is Status.VIOLATED
    assert bad.guarantee is not None and bad.guarantee.ultimate is None


@pytest.mark.parametrize(("claim", "system", "field"), [
    ({"level": 1.0, "rate": 0.01}, {"leader_accel_max": 0.1}, "claim"),
    ({"level": 0.5, "rate": 0.0}, {"leader_accel_max": 0.1}, "claim.ultimate.rate"),
    ({"level": 0.5, "rate": 1.0}, {"leader_accel_max": 0.1}, "claim.ultimate.rate"),
    ({"level": -0.5, "rate": 0.01}, {"leader_accel_max": 0.1}, "claim.ultimate.level"),
    ({"level": 0.5, "rate": 0.01}, {}, "claim.ultimate"),
])
def test_bad_ultimate_bounds_name_the_field(claim: dict, system: dict, field: str) -> None:
    doc = _certificate(1, RHO, 0.0).model_dump(exclude_none=True)
    doc["system"] = {"kind": "platoon", "vehicles": 1, "dt": 0.1, **system}
    doc["claim"]["ultimate"] = claim
    with pytest.raises(CertificateError) as err:
        parse_certificate(doc)
    fields = [f for f, _ in err.value.errors]
    assert field in fields, err.value.errors
    assert any("ultimate" in f + m for f, m in err.value.errors), err.value.errors
