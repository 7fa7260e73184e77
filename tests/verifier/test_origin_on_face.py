"""Issue 29: no region of attraction, s* or allowance where the origin lies on the box's face.

The box claim's region ``{V <= rho}`` (rho = min of V over the faces at non-zero bounds) lies in the box only
when the origin is strictly inside it.  Each case below has both Lyapunov conditions true (the verdicts must
stay ``verified``), and a float64 point ``x = delta * d`` in the box whose successor leaves the box: since
``V(x) = delta V(d)`` goes to 0 with delta, every level set ``{V <= rho}`` with rho > 0 contains such a point,
so any region claimed there would be false (independent evidence, no solver involved).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from verifier.compiled.problem import Problem
from verifier.compiled.separable_problem import expand
from verifier.encoding.splitting import origin_off_interior
from verifier.model.certificate import Certificate, SeparableLyapunov
from verifier.model.certificate_io import load_certificate
from verifier.model.known_cases import l1_lyapunov_layers, linear_controller_layers, modal_transform, separable_case
from verifier.options import ClaimOptions, SearchOptions, VerifyOptions
from verifier.results import Status
from verifier.verify import verify_certificate

K = (1.2, 8.0)
DT = 0.1


def _platoon_face_certificate(claim_rho: float | None = None) -> Certificate:
    """N = 1, u = 1.2 e_p + 8 e_v, the modal l1 V, box [0, 2] x [-2, 2] (the issue's first form)."""
    T = modal_transform(DT, K)
    doc = {
        "system": {"kind": "platoon", "vehicles": 1, "dt": DT},
        "lyapunov": {"activation": {"negative_slope": 0.1}, "layers": l1_lyapunov_layers(T, 0.1)},
        "controller": {"activation": {"negative_slope": 0.1},
                       "layers": linear_controller_layers(np.asarray([K]), 0.1),
                       "output_bounds": {"lower": [-100.0], "upper": [100.0]}},
        "region": {"lower": [0.0, -2.0], "upper": [2.0, 2.0]},
        "eps1": 0.01, "eps2": 0.005,
    }
    if claim_rho is not None:
        doc["claim"] = {"kind": "sublevel", "rho": claim_rho}
    return Certificate.model_validate(doc)


def _scalar_face_certificate() -> Certificate:
    """``x+ = -0.5 relu(x) + 3 relu(-x)`` (A = 0, B = 1, u a ReLU network), V = |x|, region [0, 1]."""
    relu = {"negative_slope": 0.0}
    doc = {
        "system": {"kind": "linear", "A": [[0.0]], "B": [[1.0]]},
        "lyapunov": {"activation": relu, "layers": l1_lyapunov_layers(np.array([[1.0]]), 0.0)},
        "controller": {"activation": relu, "layers": [{"weight": [[1.0], [-1.0]], "bias": None},
                                                      {"weight": [[-0.5, 3.0]], "bias": None}]},
        "region": {"lower": [0.0], "upper": [1.0]},
        "eps1": 0.5, "eps2": 0.25,
    }
    return Certificate.model_validate(doc)


def _separable_face_certificate() -> Certificate:
    """A true separable N = 2 twin whose vehicle 2 box is [0, 0.3] x [-0.3, 0.3] (the issue's third form)."""
    doc = separable_case(2, "holds").certificate.model_dump(mode="json", exclude_none=True)
    doc["region"]["lower"][2] = 0.0
    return Certificate.model_validate(doc)


def _leaves_box(problem: Problem, direction: np.ndarray) -> None:
    """The float64 witness: ``delta * direction`` in the box, V -> 0, its successor outside the box."""
    for delta in (1e-2, 1e-4, 1e-6):
        x = delta * direction
        assert np.all(problem.lower <= x) and np.all(x <= problem.upper)
        nxt = problem.f(x[None, :])[0]
        assert np.any(nxt < problem.lower) or np.any(nxt > problem.upper), (x, nxt)
        assert float(problem.V(x[None, :])[0]) <= delta * float(problem.V(direction[None, :])[0]) * (1 + 1e-12)


CASES = {
    # (certificate, a direction from the origin into the box whose successor leaves it, the face's index)
    "platoon-n1": (_platoon_face_certificate, np.array([0.0, -1.0]), 1),
    "scalar": (_scalar_face_certificate, np.array([1.0]), 1),
    "separable-n2": (_separable_face_certificate, np.array([0.0, 0.0, 0.0, -1.0]), 3),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_no_region_when_the_origin_is_on_a_face(name: str) -> None:
    build, direction, face = CASES[name]
    cert = build()
    problem = Problem.from_certificate(expand(cert) if isinstance(cert.lyapunov, SeparableLyapunov) else cert)
    _leaves_box(problem, direction)  # any region {V <= rho}, rho > 0, would be false
    report = verify_certificate(cert)
    assert {c: r.status for c, r in report.conditions.items()} == {
        "positivity": Status.VERIFIED, "decrease": Status.VERIFIED}  # the conditions themselves hold
    assert report.verified
    assert report.region_of_attraction is None
    assert report.region_note is not None and f"face x_{face} = 0" in report.region_note
    assert "no sublevel set of V is known to lie in the box" in report.region_note


def test_separable_expanded_monolithically_gives_no_region_either() -> None:
    options = VerifyOptions(search=SearchOptions(strategy="monolithic"))
    report = verify_certificate(_separable_face_certificate(), options)
    assert report.verified and report.region_of_attraction is None
    assert "face x_3 = 0" in (report.region_note or "")


def test_sublevel_claim_keeps_its_verdict_on_a_face() -> None:
    """The sublevel claim proves invariance itself: with the origin on the face it is violated, by a point of S
    whose float64 successor leaves the box (the rule of the box claim does not touch it)."""
    cert = _platoon_face_certificate(claim_rho=0.5)
    report = verify_certificate(cert, VerifyOptions(claim=ClaimOptions(mode="prove")))
    inv = report.conditions["invariance"]
    assert inv.status is Status.VIOLATED and inv.counterexample is not None
    problem = Problem.from_certificate(cert)
    x = np.asarray(inv.counterexample)
    assert np.all(problem.lower <= x) and np.all(x <= problem.upper) and float(problem.V(x[None, :])[0]) <= 0.5
    nxt = problem.f(x[None, :])[0]
    assert np.any(nxt < problem.lower) or np.any(nxt > problem.upper)


def test_interior_rule_names_the_face_and_the_outside() -> None:
    assert origin_off_interior(np.array([-1.0, -1.0]), np.array([1.0, 1.0])) is None
    assert "face x_2 = 0" in origin_off_interior(np.array([-1.0, -1.0]), np.array([1.0, 0.0]))
    assert "outside the box" in origin_off_interior(np.array([0.5, -1.0]), np.array([1.0, 1.0]))


def test_shared_reference_case_has_no_region() -> None:
    """``shared/cases/roa-origin-on-face.json`` (copied to tests/verifier/data): both conditions verified, no
    region and no start set; the divergent orbit from 0.999998 re-computed in float64."""
    path = Path(__file__).parent / "data" / "roa-origin-on-face.json"
    cert = load_certificate(path)
    report = verify_certificate(cert)
    assert report.verified and report.region_of_attraction is None
    assert "face x_1 = 0" in (report.region_note or "")
    problem = Problem.from_certificate(cert)
    x = np.array([[0.999998]])
    orbit = []
    for _ in range(4):
        x = problem.f(x)
        orbit.append(float(x[0, 0]))
    assert orbit[0] < 0.0 and orbit[1] > 1.0  # out of [0, 1] after one step, beyond the start after two
