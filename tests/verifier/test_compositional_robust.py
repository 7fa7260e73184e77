"""The compositional robust claim (verifier.strategies.compositional.robust) and the physics ceiling
(verifier.claims.disturbance_gain) against closed forms (issue 30).

**The robust threshold.**  A separable twin with ``W = ||P z||_1`` (P the modal transform of the vehicle
loop ``M = A - B k^T``: ``P M P^-1 = diag(l_1, l_2)``, ``0 < l_2 < l_1 < 1``), ``h = s W``, linear law.  The
leader part is ``||D w + p a_0||_1 - (1 - eps2 - Q_1 s) ||w||_1`` (``w = P z``, ``p = P (0, dt)``), at most
``||p||_1 a_max`` when ``l_1 <= 1 - eps2 - Q_1 s``, attained at ``z = 0``: the compositional proof holds
exactly for ``a_max <= a* = eps rho / (c_1 ||p||_1)``, with ``rho = min_i c_i m_i`` and m the minimum of
``||P z||_1`` on the box's faces (computed here from the faces' breakpoints, no solver).  For N = 1 with
``eps2 = (1 - l_1)(1 - 5e-3)`` the bound is tight to 0.5%: the slow-mode state ``x = rho P^-1 e_1`` with
``a_0 = a_max sign(p_1)`` gives ``V(f(x, a_0)) = l_1 rho + ||p||_1 a_max > rho`` for every ``a_max > a* / (1 -
5e-3)``: both verdicts at +-1% and +-3%, the counterexample re-checked by hand.

**The gain.**  From a_0 to the spacing error of vehicle 1 the transfer is ``dt^2 / ((z - l_1)(z - l_2))``,
whose impulse response is ``dt^2 (l_1^(t-1) - l_2^(t-1)) / (l_1 - l_2)`` (complex l for an underdamped loop);
for real positive l it does not change sign and ``G_1 = 1 / k_p`` (a constant leader a gives the steady
spacing error a / k_p).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from verifier.claims.disturbance_gain import ceiling, gains, impulse_responses, worst_leader
from verifier.claims.robust import ROBUST_INVARIANCE, ROBUST_LEVEL
from verifier.model.certificate import Certificate
from verifier.model.certificate_io import CertificateError, parse_certificate
from verifier.model.known_cases import induced_l1, modal_transform, separable_document, vehicle_loop
from verifier.options import VerifyOptions
from verifier.results import Status
from verifier.verify import verify_certificate

OPTIONS = VerifyOptions.of(workers=1, attack_time_s=0.0)
K = (1.2, 8.0)
DT = 0.1
BOX = 0.3


def _face_min(P: np.ndarray, box: float) -> float:
    """``min ||P z||_1`` over the faces of ``[-box, box]^2``: on each face segment the convex piecewise-linear
    function is smallest at an end or where a component of P z vanishes."""
    best = np.inf
    for fixed in (0, 1):
        for side in (-box, box):
            free = 1 - fixed
            ts = [-box, box]
            for row in P:  # row[fixed] side + row[free] t = 0
                if row[free] != 0.0:
                    t = -row[fixed] * side / row[free]
                    if -box <= t <= box:
                        ts.append(t)
            for t in ts:
                z = np.zeros(2)
                z[fixed], z[free] = side, t
                best = min(best, float(np.abs(P @ z).sum()))
    return best


def _twin(vehicles: int, a_max: float, eps2: float | None = None, v_scale: float = 1.0) -> tuple[Certificate, dict]:
    """The twin of the module doc and its numbers (a*, rho, P, M, l_1, p); ``v_scale``: W, h and eps1 times it
    (rho too; a* unchanged)."""
    M, E = vehicle_loop(DT, K)
    P = v_scale * modal_transform(DT, K)
    Pinv = np.linalg.inv(P)
    lam = np.diag(P @ M @ Pinv)
    l1 = float(np.max(np.abs(lam)))
    s = induced_l1(P @ E @ Pinv)
    if eps2 is None:
        eps2 = (1.0 - l1) * (1.0 - 5e-3)
    q = 0.0 if vehicles == 1 else 0.5 * (1.0 - eps2 - l1) / s
    c = q ** np.arange(vehicles, dtype=float) if vehicles > 1 else np.ones(1)
    doc = separable_document(vehicles, P, s * P, c, K, BOX, 0.5 * float(c.min()) / induced_l1(Pinv), eps2, DT)
    doc["system"]["leader_accel_max"] = a_max
    p = P @ np.array([0.0, DT])
    rho = float(np.min(c * _face_min(P, BOX)))
    a_star = eps2 * rho / (float(c[0]) * float(np.abs(p).sum()))
    return Certificate.model_validate(doc), {"a_star": a_star, "rho": rho, "P": P, "M": M, "l1": l1, "p": p,
                                             "eps2": eps2}


def _threshold(vehicles: int, eps2: float | None = None) -> float:
    return _twin(vehicles, 1.0, eps2)[1]["a_star"]


def _by_hand(cert: Certificate, n: dict, x: np.ndarray, a0: float) -> float:
    """``V(f(x, a_0)) - rho`` of the N = 1 twin by the closed form, x checked to lie in S."""
    P, M = n["P"], n["M"]
    assert abs(a0) <= cert.system.leader_accel_max * (1.0 + 1e-12)
    assert np.all(x >= np.asarray(cert.region.lower)) and np.all(x <= np.asarray(cert.region.upper))
    assert np.abs(P @ x).sum() <= n["rho"] * (1.0 + 1e-9)
    return float(np.abs(P @ (M @ x + np.array([0.0, DT * a0]))).sum() - n["rho"])


@pytest.mark.parametrize("factor", [0.97, 0.99, 1.01, 1.03])
def test_n1_robust_level_at_the_closed_form_threshold(factor: float) -> None:
    a_star = _threshold(1)
    cert, n = _twin(1, factor * a_star)
    report = verify_certificate(cert, OPTIONS)
    assert report.region_of_attraction is not None or factor > 1.0
    level, inv = report.conditions[ROBUST_LEVEL], report.conditions[ROBUST_INVARIANCE]
    if factor < 1.0:
        assert report.verified, level.message
        assert level.status is Status.VERIFIED and inv.status is Status.VERIFIED
        assert report.guarantee is not None and report.guarantee.leader_accel_max == factor * a_star
    else:
        assert not report.verified
        assert level.status is Status.VIOLATED, level.message
        x, a0 = np.asarray(level.counterexample), level.disturbance[0]
        value = _by_hand(cert, n, x, a0)  # against the closed-form rho (the verifier's is its floor, 1e-9 below)
        assert value > 0.0 and value == pytest.approx(level.max_violation, abs=1e-8 * n["rho"])
        # the slow-mode state of the module doc is one too (an independent counterexample)
        x_slow = np.linalg.inv(n["P"])[:, 0] * n["rho"] * (1.0 - 1e-9) / np.abs(np.linalg.inv(n["P"])[:, 0] @
                                                                                n["P"].T).sum()
        x_slow = x_slow * n["rho"] * (1.0 - 1e-9) / np.abs(n["P"] @ x_slow).sum()
        sign = np.sign(n["P"][0] @ x_slow) * np.sign(n["p"][0])
        assert _by_hand(cert, n, x_slow, sign * factor * a_star) > 0.0


@pytest.mark.slow
@pytest.mark.parametrize("factor", [0.97, 1.03])
def test_n1_verdict_unchanged_when_v_is_scaled(factor: float) -> None:
    a_star = _threshold(1)
    assert _twin(1, 1.0, v_scale=1e3)[1]["a_star"] == pytest.approx(a_star, rel=1e-12)
    report = verify_certificate(_twin(1, factor * a_star, v_scale=1e3)[0], OPTIONS)
    level = report.conditions[ROBUST_LEVEL]
    assert level.status is (Status.VERIFIED if factor < 1.0 else Status.VIOLATED), level.message


@pytest.mark.parametrize("factor", [0.97, 1.03])
def test_n2_compositional_threshold(factor: float) -> None:
    eps2 = 0.005
    a_star = _threshold(2, eps2)
    cert, _ = _twin(2, factor * a_star, eps2)
    report = verify_certificate(cert, OPTIONS)
    level = report.conditions[ROBUST_LEVEL]
    if factor < 1.0:
        assert report.verified and level.status is Status.VERIFIED, level.message
    else:  # the part's bound is not tight for N = 2: unknown, or violated by a float64-checked state
        assert not report.verified and level.status is not Status.VERIFIED
        if level.status is Status.VIOLATED:
            x = np.asarray(level.counterexample)
            assert level.max_violation is not None and level.max_violation > 0.0
            assert np.all(x >= np.asarray(cert.region.lower)) and np.all(x <= np.asarray(cert.region.upper))


def test_no_leader_bound_is_todays_report() -> None:
    cert, _ = _twin(2, 0.0, 0.005)
    doc = json.loads(cert.model_dump_json(exclude_none=True))
    del doc["system"]["leader_accel_max"]
    plain = verify_certificate(Certificate.model_validate(doc), OPTIONS).json_data()
    zero = verify_certificate(cert, OPTIONS).json_data()
    assert set(plain["conditions"]) == set(zero["conditions"]) == {"positivity", "decrease"}
    assert "leader_ceiling" not in plain["guarantee"] and "leader_ceiling" not in zero["guarantee"]
    assert plain["guarantee"]["leader_accel_max"] == 0.0


def test_ceiling_in_the_report() -> None:
    a_star = _threshold(2, 0.005)
    cert, _ = _twin(2, 0.5 * a_star, 0.005)
    data = verify_certificate(cert, OPTIONS).json_data()
    ceil = data["guarantee"]["leader_ceiling"]
    assert ceil["exact"] and ceil["gain_k"] == list(K)
    assert ceil["spacing_gain"][0] == pytest.approx(1.0 / K[0], rel=1e-9)
    assert ceil["ceiling_accel_max"] == pytest.approx(BOX / max(ceil["spacing_gain"]), rel=1e-12)
    assert ceil["statement"].startswith("certified a_max")


def test_velocity_disturbance_refused_in_one_line() -> None:
    cert, _ = _twin(1, 0.1)
    doc = json.loads(cert.model_dump_json(exclude_none=True))
    doc["system"]["velocity_disturbance_max"] = 0.01
    with pytest.raises(CertificateError, match="leader's acceleration only"):
        parse_certificate(doc)


def test_monolithic_strategy_refused_under_the_leader() -> None:
    cert, _ = _twin(1, 0.1)
    with pytest.raises(ValueError, match="sublevel claim of an expanded V"):
        verify_certificate(cert, VerifyOptions.of(workers=1, attack_time_s=0.0, strategy="monolithic"))


# ---- the physics ceiling -------------------------------------------------------------------------------

def _by_formula(k: tuple[float, float], steps: int) -> np.ndarray:
    """Vehicle 1's impulse response from the transfer's poles (module doc): shape (steps,), t = 1..steps."""
    F = np.array([[1.0, DT], [-DT * k[0], 1.0 - DT * k[1]]])
    lam = np.linalg.eigvals(F).astype(complex)
    t = np.arange(1, steps + 1)
    return np.real(DT ** 2 * (lam[0] ** (t - 1) - lam[1] ** (t - 1)) / (lam[0] - lam[1]))


@pytest.mark.parametrize("k", [(1.2, 8.0), (5.0, 3.0), (0.7, 8.9)])
def test_vehicle_1_gain_against_the_poles(k: tuple[float, float]) -> None:
    G, steps = gains(k, DT, 1)
    h = impulse_responses(k, DT, 1, steps)[:, 0]
    np.testing.assert_allclose(h, _by_formula(k, steps), rtol=1e-9, atol=1e-15)
    assert G[0] == pytest.approx(float(np.abs(_by_formula(k, steps)).sum()), rel=1e-10)
    assert G[0] >= 1.0 / k[0] * (1.0 - 1e-12)  # the l1 norm is at least the DC gain 1 / k_p
    if np.all(np.isreal(np.linalg.eigvals(np.array([[1.0, DT], [-DT * k[0], 1.0 - DT * k[1]]])))):
        assert G[0] == pytest.approx(1.0 / k[0], rel=1e-10)  # no sign change: G_1 = 1 / k_p
    else:
        assert G[0] > 1.1 / k[0]  # underdamped: above the DC gain (0.243 against 0.2 for k = (5, 3))


def test_bang_bang_leader_attains_the_gain_and_it_grows_with_n() -> None:
    N, a = 10, 0.7
    G, steps = gains(K, DT, N)
    assert np.all(np.diff(G) >= -1e-12) and G[-1] > G[0]
    h = impulse_responses(K, DT, N, steps)
    lead = worst_leader(h[:, -1], a)  # drives vehicle N's spacing error to a G_N at step `steps`
    X = np.zeros((N, 2))  # an own simulation of the linearised cascade, paper eq. 5
    for a0 in lead:
        u = X @ np.asarray(K)
        prev = np.concatenate([[a0], u[:-1]])
        X = np.stack([X[:, 0] + DT * X[:, 1], X[:, 1] + DT * (prev - u)], axis=1)
    assert X[-1, 0] == pytest.approx(a * G[-1], rel=1e-9)
    rng = np.random.default_rng(0)  # no other leader within the bound does better
    for _ in range(5):
        X = np.zeros((N, 2))
        for a0 in a * rng.choice([-1.0, 1.0], size=steps):
            u = X @ np.asarray(K)
            prev = np.concatenate([[a0], u[:-1]])
            X = np.stack([X[:, 0] + DT * X[:, 1], X[:, 1] + DT * (prev - u)], axis=1)
        assert np.all(np.abs(X[:, 0]) <= a * G * (1.0 + 1e-9))
    lower, upper = -np.tile([0.5, 1.0], N), np.tile([0.4, 1.0], N)
    assert ceiling(G, lower, upper) == pytest.approx(0.4 / G[-1], rel=1e-12)


def test_unstable_linearisation_is_one_line() -> None:
    with pytest.raises(ValueError, match="not stable"):
        gains((-1.0, 1.0), DT, 3)


def test_roundoff_is_no_counterexample() -> None:
    from verifier.claims.stage import separable_robust_beyond_roundoff
    from verifier.compiled.separable_problem import SeparableProblem
    from verifier.results import ConditionResult, RegionOfAttraction

    cert, n = _twin(1, 0.1)
    sp = SeparableProblem.from_certificate(cert)
    region = RegionOfAttraction(rho=n["rho"], box_fraction=0.1, claim="test")
    fake = ConditionResult(status=Status.VIOLATED, max_violation=1e-18, counterexample=[0.01, 0.0],
                           disturbance=[0.1, 0.0], solve_time_s=0.0, mode="prove", tolerance=0.0)
    assert separable_robust_beyond_roundoff(sp, ROBUST_LEVEL, fake, region).status is Status.UNKNOWN
    real = fake.model_copy(update={"max_violation": 1e-3})
    assert separable_robust_beyond_roundoff(sp, ROBUST_LEVEL, real, region).status is Status.VIOLATED
