"""The sublevel claim (verifier.claims.sublevel) and the start set (verifier.claims.start_set) against closed forms,
against the box claim where both hold, and against independent sampling (issue 22)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from verifier.claims.start_set import start_scale
from verifier.claims.sublevel import (
    INVARIANCE,
    build_invariance,
    build_sublevel_decrease,
    in_sublevel,
    invariance_violation,
    sample_sublevel,
)
from verifier.compiled.problem import CompiledNetwork, Problem
from verifier.model.certificate import Certificate, Layer, Network
from verifier.model.certificate_io import CertificateError, certificate_to_json, parse_certificate
from verifier.model.known_cases import platoon_case
from verifier.model.polyhedral import max_abs, max_abs_network
from verifier.options import VerifyOptions
from verifier.results import Status
from verifier.solvers.highs_backend import HighsSolver, SolveOptions
from verifier.verify import verify_certificate

OPTIONS = VerifyOptions.of(workers=1, attack_time_s=0.0)


def _abs_v() -> dict:
    return {"activation": {"kind": "relu"}, "layers": [{"weight": [[1.0], [-1.0]]}, {"weight": [[1.0, 1.0]]}]}


def clamp_case(rho: float | None) -> Certificate:
    """``x+ = 1.2 x + clamp(-0.5 x, -0.1, 0.1)`` on [-1, 1], ``V = |x|``, eps2 = 0.1: the decrease holds exactly
    for ``|x| <= 1/3`` (``1.2 |x| - 0.1 <= 0.9 |x|``; ``0.7 |x| <= 0.9 |x|`` where the clamp is off)."""
    doc = {"system": {"kind": "linear", "A": [[1.2]], "B": [[1.0]]}, "lyapunov": _abs_v(),
           "controller": {"layers": [{"weight": [[-0.5]]}], "output_bounds": {"lower": [-0.1], "upper": [0.1]}},
           "region": {"lower": [-1.0], "upper": [1.0]}, "eps1": 0.5, "eps2": 0.1}
    if rho is not None:
        doc["claim"] = {"kind": "sublevel", "rho": rho}
    return parse_certificate(doc)


def swap_case(rho: float | None, scale: float = 1.0) -> Certificate:
    """``x+ = 0.9 (x2, x1)`` on ``[-1, 1] x [-0.5, 0.5]``, ``V = scale ||x||_1`` (decrease everywhere, eps2
    0.05): f(x) stays in the box for every x of the box with ``V <= rho`` iff ``0.9 rho / scale <= 0.5``."""
    C = np.array([[1.0, 1.0], [1.0, -1.0]]) * scale  # ||x||_1 = max(|x1 + x2|, |x1 - x2|)
    doc = {"system": {"kind": "linear", "A": [[0.0, 0.9], [0.9, 0.0]], "B": [[1.0], [0.0]]},
           "lyapunov": json.loads(max_abs_network(C).model_dump_json()),
           "controller": {"layers": [{"weight": [[0.0, 0.0]]}]},
           "region": {"lower": [-1.0, -0.5], "upper": [1.0, 0.5]}, "eps1": 0.5 * scale, "eps2": 0.05}
    if rho is not None:
        doc["claim"] = {"kind": "sublevel", "rho": rho * scale}
    return parse_certificate(doc)


def _max(milp) -> float:
    result = HighsSolver().solve(milp, SolveOptions())
    assert result.objective is not None
    return result.objective


# ---- the MILPs against closed forms ---------------------------------------------------------------------

@pytest.mark.parametrize("rho, worst", [(0.35, 1.2 * 0.35 - 0.1 - 0.9 * 0.35), (0.3, 0.0), (0.2, 0.0)])
def test_sublevel_decrease_milp_is_the_closed_form(rho, worst):
    built = build_sublevel_decrease(Problem.from_certificate(clamp_case(rho)))
    assert _max(built.milp) == pytest.approx(worst, abs=1e-9)


@pytest.mark.parametrize("rho", [0.5, 0.6])
def test_invariance_milp_is_the_closed_form(rho):
    problem = Problem.from_certificate(swap_case(rho))
    # f_2 = 0.9 x1 with |x1| <= min(1, rho) on S: max f_2 - 0.5 = 0.9 rho - 0.5
    assert _max(build_invariance(problem, 1, True).milp) == pytest.approx(0.9 * rho - 0.5, abs=1e-9)
    assert _max(build_invariance(problem, 0, False).milp) == pytest.approx(0.45 - 1.0, abs=1e-9)


def test_no_sampled_point_of_the_sublevel_set_beats_the_milp():
    """Random controller and l1-like V on a platoon box: the MILP maxima bound every sampled point of S."""
    rng = np.random.default_rng(3)
    case = platoon_case(1, holds=True, box=1.0)
    doc = json.loads(certificate_to_json(case.certificate))
    doc["lyapunov"] = json.loads(max_abs_network(rng.normal(size=(5, 2))).model_dump_json())
    doc["claim"] = {"kind": "sublevel", "rho": 0.7}
    problem = Problem.from_certificate(parse_certificate(doc))
    X = sample_sublevel(problem, 20000, seed=5)
    assert len(X) > 1000 and in_sublevel(problem, X).all()
    assert _max(build_sublevel_decrease(problem).milp) >= problem.decrease_violation(X).max() - 1e-9
    F = problem.f(X)
    for j in range(2):
        assert _max(build_invariance(problem, j, True).milp) >= (F[:, j] - problem.upper[j]).max() - 1e-9
        assert _max(build_invariance(problem, j, False).milp) >= (problem.lower[j] - F[:, j]).max() - 1e-9


# ---- verdicts --------------------------------------------------------------------------------------------

def test_the_box_claim_fails_where_the_sublevel_claim_holds():
    assert verify_certificate(clamp_case(None), OPTIONS).conditions["decrease"].status is Status.VIOLATED
    report = verify_certificate(clamp_case(0.3), OPTIONS)
    assert report.verified, report
    assert set(report.conditions) == {"positivity", "decrease", INVARIANCE}
    assert report.conditions["decrease"].proven is not None
    roa = report.region_of_attraction
    assert roa is not None and roa.rho == 0.3
    assert roa.start_scale == pytest.approx(0.3, rel=1e-5) and roa.start_scale <= 0.3
    assert roa.start_box is not None and roa.start_box.upper[0] == pytest.approx(0.3, rel=1e-5)


@pytest.mark.parametrize("attack", [0.0, 4.0])
def test_a_counterexample_lies_in_the_sublevel_set(attack):
    report = verify_certificate(clamp_case(0.35), OPTIONS.replace(attack_time_s=attack))
    dec = report.conditions["decrease"]
    assert dec.status is Status.VIOLATED and not report.verified and report.region_of_attraction is None
    x = np.array(dec.counterexample)
    assert 1.0 / 3.0 < abs(x[0]) <= 0.35 and dec.max_violation > 0.0


@pytest.mark.parametrize("scale", [1e-6, 1.0, 1e6])
def test_invariance_verdicts_in_any_units_of_v(scale):
    held = verify_certificate(swap_case(0.55, scale), OPTIONS)
    assert held.verified, held.conditions
    assert held.region_of_attraction is not None
    assert held.region_of_attraction.start_scale == pytest.approx(0.55 / 1.5, rel=1e-5)
    failed = verify_certificate(swap_case(0.6, scale), OPTIONS)
    inv = failed.conditions[INVARIANCE]
    assert inv.status is Status.VIOLATED and failed.conditions["decrease"].status is Status.VERIFIED
    problem = Problem.from_certificate(swap_case(0.6, scale))
    x = np.array(inv.counterexample)
    assert in_sublevel(problem, x)[0] and invariance_violation(problem, x)[0] > 0.0


def test_sublevel_claim_holds_at_the_box_claims_level():
    """Where the box claim holds with its rho, the sublevel claim at that rho holds too (cross-check)."""
    box = verify_certificate(swap_case(None), OPTIONS)
    assert box.verified and box.region_of_attraction is not None
    rho = box.region_of_attraction.rho  # min of ||x||_1 on the boundary: 0.5, less the tolerance
    assert rho == pytest.approx(0.5, abs=1e-5)
    doc = json.loads(certificate_to_json(swap_case(None)))
    doc["claim"] = {"kind": "sublevel", "rho": rho}
    sub = verify_certificate(parse_certificate(doc), OPTIONS)
    assert sub.verified
    assert sub.region_of_attraction.start_scale == pytest.approx(box.region_of_attraction.start_scale, rel=1e-9)


# ---- the start set ----------------------------------------------------------------------------------------

def test_start_scale_against_dense_samples():
    rng = np.random.default_rng(0)
    C = rng.normal(size=(6, 3))
    lower, upper = np.array([-1.0, -2.0, -0.5]), np.array([1.0, 2.0, 0.5])
    zero = CompiledNetwork.from_model(Network(layers=[Layer(weight=[[0.0, 0.0, 0.0]])]))
    problem = Problem(CompiledNetwork.from_model(max_abs_network(C)), zero, np.eye(3), np.zeros((3, 1)),
                      (np.arange(3),), lower, upper, 0.0, 0.0, "linear")
    rho = 0.8
    s = start_scale(problem, rho, VerifyOptions())
    corners = np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T * upper
    exact = rho / max_abs(C, corners).max()  # a convex V is largest at a corner
    assert s <= exact and s == pytest.approx(exact, rel=1e-5)
    X = rng.uniform(s * lower, s * upper, size=(50000, 3))
    assert (max_abs(C, X) <= rho).all()
    assert (max_abs(C, 1.001 * s * corners) > rho).any()  # tight: a slightly larger box leaves the set


def test_start_scale_with_biases_by_bisection():
    """``V(x) = relu(x + 0.1) + relu(0.1 - x) - 0.2 = max(|x| - 0.1, 0)``: ``max_{[-s, s]} V = s - 0.1``, so
    rho = 0.5 gives s* = 0.6."""
    doc = {"system": {"kind": "linear", "A": [[0.5]], "B": [[1.0]]},
           "lyapunov": {"activation": {"kind": "relu"},
                        "layers": [{"weight": [[1.0], [-1.0]], "bias": [0.1, 0.1]},
                                   {"weight": [[1.0, 1.0]], "bias": [-0.2]}]},
           "controller": {"layers": [{"weight": [[0.0]]}]},
           "region": {"lower": [-1.0], "upper": [1.0]}, "eps1": 0.0, "eps2": 0.0}
    problem = Problem.from_certificate(parse_certificate(doc))
    s = start_scale(problem, 0.5, VerifyOptions())
    assert 0.6 - 2.0 ** -11 <= s <= 0.6


# ---- the document -----------------------------------------------------------------------------------------

def _errors(doc: dict) -> list[str]:
    with pytest.raises(CertificateError) as info:
        parse_certificate(doc)
    return [f for f, _ in info.value.errors]


@pytest.mark.parametrize("claim, field", [
    ({"kind": "sublevel", "rho": 0.0}, "claim.rho"),
    ({"kind": "sublevel", "rho": -1.0}, "claim.rho"),
    ({"kind": "sublevel"}, "claim.rho"),
    ({"kind": "box", "rho": 1.0}, "claim.kind"),
    ({"kind": "sublevel", "rho": 1.0, "extra": 1}, "claim.extra"),
    ({"kind": "sublevel", "rho": 1e300}, "claim.rho"),
])
def test_bad_claims_name_the_field(claim, field):
    doc = json.loads(certificate_to_json(swap_case(None)))
    doc["claim"] = claim
    assert field in _errors(doc)


def test_the_claim_is_optional_and_round_trips():
    cert = swap_case(0.5)
    assert cert.claim is not None and cert.claim.rho == 0.5
    assert parse_certificate(json.loads(certificate_to_json(cert))) == cert
    assert swap_case(None).claim is None
