"""The robust claim (verifier.claims.robust) and the guarantee (verifier.claims.guarantee) against closed forms (issue
30).

A platoon with the linear law ``u_i = k^T x_i`` (clamp inactive) and ``V(x) = ||T x||_1``: with ``G = T M
T^-1`` (M the closed loop) and ``c = T e`` (e: where the leader's a_0 enters, dt in vehicle 1's speed
error), ``V(f(x, a_0)) = ||G w + c a_0||_1`` for ``w = T x``.  Over the cross-polytope ``||w||_1 <= rho``
this convex function of (w, a_0) is largest at a vertex ``w = +-rho e_j``, ``a_0 = +-a``, so ``{V <= rho}``
is robustly invariant exactly for ``a <= a*``, the root of ``max_j ||rho G_j + c a||_1 = rho`` (bisection
below, on numbers only).  The box is chosen 1.5 times the cross-polytope's extent, so box invariance follows
and ``robust_level`` decides.
"""

from __future__ import annotations

import numpy as np
import pytest

from verifier.claims.robust import ROBUST_INVARIANCE, ROBUST_LEVEL, robust_conditions
from verifier.claims.stage import robust_beyond_roundoff
from verifier.compiled.disturbance import grid, platoon_disturbance
from verifier.compiled.linear import PAPER_GAINS, closed_loop_matrix
from verifier.compiled.problem import Problem
from verifier.compiled.scaling import normalised
from verifier.model.certificate import Certificate
from verifier.model.certificate_io import CertificateError, parse_certificate
from verifier.model.known_cases import l1_lyapunov_layers, linear_controller_layers, platoon_lyapunov_transform
from verifier.options import VerifyOptions
from verifier.results import ConditionResult, Status
from verifier.verify import verify_certificate

OPTIONS = VerifyOptions.of(workers=1, attack_time_s=0.0)
SLOPE = 0.1
DT = 0.1


def _closed_form(vehicles: int, rho: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """``(T, M, e, a*)`` of the module doc."""
    T = platoon_lyapunov_transform(vehicles, DT)
    M = closed_loop_matrix(vehicles, DT, PAPER_GAINS)
    e = np.zeros(2 * vehicles)
    e[1] = DT
    G, c = T @ M @ np.linalg.inv(T), T @ e

    def worst(a: float) -> float:  # max over the vertices w = +-rho e_j and a_0 = +-a
        return max(np.abs(s * rho * G[:, j] + c * a).sum() for j in range(G.shape[1]) for s in (-1.0, 1.0))

    assert worst(0.0) < rho
    lo, hi = 0.0, 1.0
    while worst(hi) <= rho:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if worst(mid) <= rho else (lo, mid)
    return T, M, e, lo


def _certificate(vehicles: int, rho: float, a_max: float, v_scale: float = 1.0, **system: float) -> Certificate:
    T, M, _, _ = _closed_form(vehicles, rho)
    extent = rho * np.abs(np.linalg.inv(T)).max(axis=1)  # max |x_k| over ||T x||_1 <= rho
    rate = np.abs(T @ M @ np.linalg.inv(T)).sum(axis=0).max()
    layers = l1_lyapunov_layers(T, SLOPE)
    layers[-1]["weight"] = [[w * v_scale for w in layers[-1]["weight"][0]]]
    doc = {
        "system": {"kind": "platoon", "vehicles": vehicles, "dt": DT, "leader_accel_max": a_max, **system},
        "lyapunov": {"activation": {"kind": "leaky_relu", "negative_slope": SLOPE}, "layers": layers},
        "controller": {"activation": {"kind": "leaky_relu", "negative_slope": SLOPE},
                       "layers": linear_controller_layers(np.asarray([PAPER_GAINS]), SLOPE),
                       "output_bounds": {"lower": [-1000.0], "upper": [1000.0]}},
        "region": {"lower": (-1.5 * extent).tolist(), "upper": (1.5 * extent).tolist()},
        "eps1": 0.5 * v_scale / np.abs(np.linalg.inv(T)).sum(axis=0).max(), "eps2": 0.5 * (1.0 - rate),
        "claim": {"kind": "sublevel", "rho": rho * v_scale},
    }
    return Certificate.model_validate(doc)


def _robust(cert: Certificate) -> dict[str, ConditionResult]:
    problem = Problem.from_certificate(cert)
    units, _ = normalised(problem)
    return robust_conditions(problem, units, OPTIONS)


def _by_hand(cert: Certificate, vehicles: int, rho: float, r: ConditionResult) -> None:
    """The counterexample (x, a_0) re-checked with the closed form: x in S, ``||T (M x + e a_0)||_1 > rho``."""
    T, M, e, _ = _closed_form(vehicles, rho)
    x, d = np.asarray(r.counterexample), np.asarray(r.disturbance)
    assert abs(d[0]) <= cert.system.leader_accel_max and np.all(d[1:] == 0.0)
    assert np.abs(T @ x).sum() <= rho
    assert np.all(x >= cert.region.lower) and np.all(x <= cert.region.upper)
    value = np.abs(T @ (M @ x + e * d[0])).sum() - rho
    assert value > 0.0
    assert value == pytest.approx(r.max_violation, rel=1e-6, abs=1e-12)


@pytest.mark.parametrize("vehicles", [1, 2])
@pytest.mark.parametrize("factor", [0.97, 0.99, 1.01, 1.03])
def test_robust_level_at_the_closed_form_threshold(vehicles: int, factor: float) -> None:
    rho = 1.0
    a_star = _closed_form(vehicles, rho)[3]
    cert = _certificate(vehicles, rho, factor * a_star)
    results = _robust(cert)
    assert results[ROBUST_INVARIANCE].status is Status.VERIFIED  # the box is 1.5 times {V <= rho}
    level = results[ROBUST_LEVEL]
    if factor < 1.0:
        assert level.status is Status.VERIFIED, level.message
        assert level.upper_bound is not None and level.upper_bound < 0.0
    else:
        assert level.status is Status.VIOLATED, level.message
        _by_hand(cert, vehicles, rho, level)


@pytest.mark.parametrize("factor", [0.97, 1.03])
def test_verdict_unchanged_when_v_and_rho_are_scaled(factor: float) -> None:
    a_star = _closed_form(1, 1.0)[3]
    for v_scale in (3.0, 1e-3):
        level = _robust(_certificate(1, 1.0, factor * a_star, v_scale=v_scale))[ROBUST_LEVEL]
        assert level.status is (Status.VERIFIED if factor < 1.0 else Status.VIOLATED), (v_scale, level.message)


def test_the_whole_report_and_its_guarantee() -> None:
    rho, vehicles = 1.0, 1
    T, _, _, a_star = _closed_form(vehicles, rho)
    cert = _certificate(vehicles, rho, 0.97 * a_star, headway=6.0, min_gap=0.5)
    report = verify_certificate(cert, OPTIONS)
    assert report.verified, {k: (r.status, r.message) for k, r in report.conditions.items()}
    assert set(report.conditions) == {"positivity", "decrease", "invariance", ROBUST_INVARIANCE, ROBUST_LEVEL}
    g = report.guarantee
    assert g is not None and g.leader_accel_max == pytest.approx(0.97 * a_star)
    # the smallest spacing error over the cross-polytope ||T x||_1 <= rho is at a vertex: -rho max_j |T^-1_0j|
    closed = 6.0 - rho * np.abs(np.linalg.inv(T)[0]).max()
    assert 0.5 < closed - 1e-5 <= g.min_gap_m <= closed  # far above the box's own bound, 6 - 1.5 (6 - closed)
    assert g.headway_m == 6.0 and g.required_gap_m == 0.5 and g.collision_free is True
    assert any("|a_0(k)| <=" in a for a in g.assumptions)
    data = report.json_data()
    assert set(data["guarantee"]) >= {"leader_accel_max", "start_scale", "start_box", "min_gap_m", "headway_m",
                                      "assumptions"}


def test_a_nominal_report_says_leader_at_constant_speed() -> None:
    cert = _certificate(1, 1.0, 0.0)
    assert cert.system.leader_accel_max == 0.0 and Problem.from_certificate(cert).disturbance is None
    report = verify_certificate(cert, OPTIONS)
    assert report.verified and set(report.conditions) == {"positivity", "decrease", "invariance"}
    g = report.guarantee
    assert g is not None and g.leader_accel_max == 0.0 and g.min_gap_m is None and g.headway_m is None
    assert any("constant speed" in a for a in g.assumptions)
    assert any("no headway declared" in a and "'collision-free' only where" in a for a in g.assumptions)


def test_velocity_disturbance_enters_every_speed_error() -> None:
    system = _certificate(2, 1.0, 0.5, velocity_disturbance_max=0.01).system
    dist = platoon_disturbance(system)
    assert dist is not None and dist.E.shape == (4, 3)
    assert dist.E[:, 0].tolist() == [0.0, DT, 0.0, 0.0] and dist.E[:, 1:].tolist() == [[0, 0], [1, 0], [0, 0], [0, 1]]
    D = grid(dist)
    assert np.all(np.abs(D) <= dist.bound) and D[:, 0].min() == -0.5 and np.abs(D[:, 1:]).max() == 0.01


def test_round_off_is_not_a_robust_counterexample() -> None:
    cert = _certificate(1, 1.0, 0.5)
    problem = Problem.from_certificate(cert)
    x = np.asarray(cert.region.upper) * 0.1
    fake = ConditionResult(status=Status.VIOLATED, max_violation=1e-18, counterexample=x.tolist(),
                           disturbance=[0.5, 0.0], solve_time_s=0.0, mode="prove", tolerance=0.0)
    assert robust_beyond_roundoff(problem, ROBUST_LEVEL, fake).status is Status.UNKNOWN
    real = fake.model_copy(update={"max_violation": 1e-3})
    assert robust_beyond_roundoff(problem, ROBUST_LEVEL, real).status is Status.VIOLATED


@pytest.mark.parametrize(("system", "field"), [
    ({"leader_accel_max": 1.0}, "system.leader_accel_max"),
    ({"leader_accel_max": -1.0}, "system.leader_accel_max"),
    ({"min_gap": 0.2}, "system.min_gap"),
    ({"headway": 0.5, "min_gap": 0.6}, "system.min_gap"),
    ({"headway": -1.0}, "system.headway"),
])
def test_bad_safety_data_names_the_field(system: dict, field: str) -> None:
    doc = _certificate(1, 1.0, 0.0).model_dump(exclude_none=True)
    doc.pop("claim")
    doc["system"] = {"kind": "platoon", "vehicles": 1, "dt": DT, **system}
    with pytest.raises(CertificateError) as err:
        parse_certificate(doc)
    assert field in [f for f, _ in err.value.errors], err.value.errors
