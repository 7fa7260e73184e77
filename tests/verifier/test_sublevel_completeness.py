"""Issue 29, completeness of the sublevel claim: a tiny rho is solved in units of its own level set, and a
solver point just above rho is pulled back into S when V has biases (closed forms, float64 re-checks)."""

from __future__ import annotations

import numpy as np
import pytest

from verifier.claims.level_point import into_level
from verifier.claims.sublevel import INVARIANCE, level_box
from verifier.compiled.problem import Problem
from verifier.model.certificate_io import parse_certificate
from verifier.options import VerifyOptions
from verifier.results import Status
from verifier.verify import verify_certificate

OPTIONS = VerifyOptions.of(workers=1, attack_time_s=0.0)


def _abs_v(bias: bool) -> dict:
    """``V = |x|`` on [-1, 1]; with ``bias`` a third neuron ``relu(x - 5)`` (never active there) gives V biases."""
    if not bias:
        return {"activation": {"kind": "relu"}, "layers": [{"weight": [[1.0], [-1.0]]}, {"weight": [[1.0, 1.0]]}]}
    return {"activation": {"kind": "relu"}, "layers": [{"weight": [[1.0], [-1.0], [1.0]], "bias": [0.0, 0.0, -5.0]},
                                                       {"weight": [[1.0, 1.0, 1.0]]}]}


def _scalar(a: float, k: float, rho: float, bias: bool = False, eps2: float = 0.1):
    """``x+ = a x + clamp(k x, -0.1, 0.1)`` on [-1, 1], V = |x| (decrease holds near 0 iff |a + k| <= 0.9)."""
    return parse_certificate({
        "system": {"kind": "linear", "A": [[a]], "B": [[1.0]]}, "lyapunov": _abs_v(bias),
        "controller": {"layers": [{"weight": [[k]]}], "output_bounds": {"lower": [-0.1], "upper": [0.1]}},
        "region": {"lower": [-1.0], "upper": [1.0]}, "eps1": 0.5, "eps2": eps2,
        "claim": {"kind": "sublevel", "rho": rho}})


@pytest.mark.parametrize("rho", [1e-12, 1e-6])
def test_a_tiny_true_level_is_verified(rho: float) -> None:
    """``x+ = 1.2 x + clamp(-0.5 x)``: 0.7 |x| <= 0.9 |x| on |x| <= 1/3; before the fix the decrease was unknown
    (the tolerance followed V's scale on the whole box, 1e-8 against a level of 1e-12)."""
    report = verify_certificate(_scalar(1.2, -0.5, rho), OPTIONS)
    assert {c: r.status for c, r in report.conditions.items()} == {
        "positivity": Status.VERIFIED, "decrease": Status.VERIFIED, INVARIANCE: Status.VERIFIED}
    assert report.conditions["decrease"].tolerance <= 4e-6 * rho  # relative to the level (V on S is 2 rho), not the box
    assert report.region_of_attraction is not None and report.region_of_attraction.rho == rho


def test_a_tiny_false_level_is_violated_by_a_point_of_it() -> None:
    """``x+ = 1.2 x`` (no control): ``V(f) = 1.2 |x| > 0.9 |x|`` at every x != 0 of S."""
    rho = 1e-12
    cert = _scalar(1.2, 0.0, rho)
    result = verify_certificate(cert, OPTIONS).conditions["decrease"]
    assert result.status is Status.VIOLATED and result.counterexample is not None
    x = np.asarray(result.counterexample)
    problem = Problem.from_certificate(cert)
    assert abs(x[0]) <= rho and float(problem.decrease_violation(x[None, :])[0]) > 0.0


def test_level_box_bounds_s_by_positivity() -> None:
    problem = Problem.from_certificate(_scalar(1.2, -0.5, 1e-3))
    lo, hi = level_box(problem, 0.5)
    assert hi[0] >= 1e-3 / 0.5 and hi[0] <= 1.001 * 2e-3 and lo[0] == -hi[0]
    assert level_box(problem, None) is None  # no proven eps1: the region's own units
    assert level_box(Problem.from_certificate(_scalar(1.2, -0.5, 0.3)), 0.5) is None  # S is not small


def test_a_point_just_above_the_level_is_pulled_back_when_v_has_biases() -> None:
    problem = Problem.from_certificate(_scalar(1.2, 0.0, 0.5, bias=True))
    assert problem.lyapunov.has_bias
    x = into_level(problem, np.array([0.5 + 1e-9]))
    v = float(problem.V(x[None, :])[0])
    assert v <= 0.5 and v >= 0.5 - 1e-12  # in S, next to where the solver put it
    inside = into_level(problem, np.array([0.25]))
    assert inside[0] == 0.25  # a point of S is kept as it is


def test_a_false_claim_on_a_biased_v_is_violated() -> None:
    report = verify_certificate(_scalar(1.2, 0.0, 0.5, bias=True), OPTIONS)
    result = report.conditions["decrease"]
    assert result.status is Status.VIOLATED
    x = np.asarray(result.counterexample)
    problem = Problem.from_certificate(_scalar(1.2, 0.0, 0.5, bias=True))
    assert float(problem.V(x[None, :])[0]) <= 0.5 and float(problem.decrease_violation(x[None, :])[0]) > 0.0


@pytest.mark.parametrize("level", [0.5, 0.3, 1e-7, 0.123456789])
def test_a_point_just_above_the_level_is_scaled_into_s_when_v_is_bias_free(level: float) -> None:
    """One function serves the sublevel and the robust claims: along the ray for a bias-free V, with retries
    where round-off leaves the first scaling above the level (the float64 V decides)."""
    problem = Problem.from_certificate(_scalar(1.2, 0.0, level))
    assert not problem.lyapunov.has_bias
    for above in (level * (1 + 1e-9), level * (1 + 1e-15), np.nextafter(level, 1.0)):
        for sign in (1.0, -1.0):
            x = into_level(problem, np.array([sign * above]))
            v = float(problem.V(x[None, :])[0])
            assert v <= level and v >= level * (1 - 1e-9)
            assert np.sign(x[0]) == sign
    assert into_level(problem, np.array([5.0]))[0] == pytest.approx(level, rel=1e-9)  # clipped to 1, then scaled
