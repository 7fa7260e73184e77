"""Verdicts do not depend on units (issue 15): V and eps1 scaled together, and the whole problem scaled.

Both claims are homogeneous in V (``V, eps1 -> s V, s eps1`` multiplies both violations by s), and for
bias-free networks with the clamp scaled too, scaling the state is a symmetry.  Before the units were
normalised, the just-violated N=2 case with V scaled by 1e-7 was reported ``verified``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from verifier.compiled.problem import Problem
from verifier.compiled.scaling import Units, choose_units, normalise, normalised, power_of_two, scale_points
from verifier.model.certificate import Certificate, Layer, OutputBounds
from verifier.model.certificate_io import load_certificate
from verifier.model.known_cases import platoon_case, scalar_case
from verifier.options import VerifyOptions
from verifier.results import Status
from verifier.verify import verify_certificate

from .factories import LINEAR_2D, random_certificate

SCALES = [1e-8, 1e-4, 1.0, 1e4, 1e8]
ROOT = Path(__file__).resolve().parents[2]
DATA = Path(__file__).resolve().parent / "data"
# the MILP path: the attack would find the failing cases' counterexamples before any MILP is solved
MILP_ONLY = dict(time_limit_s=60, attack_time_s=0.0)


def scale_v(cert: Certificate, s: float) -> Certificate:
    """V's last layer (weights and bias) and eps1 times ``s``: the same claim in other units of V."""
    layers = list(cert.lyapunov.layers)
    last = layers[-1]
    layers[-1] = Layer(weight=(np.asarray(last.weight) * s).tolist(),
                       bias=None if last.bias is None else (np.asarray(last.bias) * s).tolist())
    return cert.model_copy(update={"lyapunov": cert.lyapunov.model_copy(update={"layers": layers}),
                                   "eps1": cert.eps1 * s})


def scale_state(cert: Certificate, c: float) -> Certificate:
    """The region and the clamp times ``c``: a symmetry of the claim for bias-free networks."""
    lower, upper = cert.region.arrays()
    region = cert.region.model_copy(update={"lower": (lower * c).tolist(), "upper": (upper * c).tolist()})
    ob = cert.controller.output_bounds
    bounds = OutputBounds(lower=[v * c for v in ob.lower], upper=[v * c for v in ob.upper])
    ctrl = cert.controller.model_copy(update={"output_bounds": bounds})
    return cert.model_copy(update={"region": region, "controller": ctrl})


def _statuses(cert: Certificate, **options) -> dict[str, Status]:
    report = verify_certificate(cert, VerifyOptions.of(**options))
    return {name: r.status for name, r in report.conditions.items()}


@pytest.mark.slow
@pytest.mark.parametrize("holds", [True, False])
@pytest.mark.parametrize("s", SCALES)
def test_platoon_verdicts_invariant_to_the_units_of_v(holds, s):
    case = platoon_case(1, holds)
    want = Status.VERIFIED if holds else Status.VIOLATED
    assert _statuses(scale_v(case.certificate, s), **MILP_ONLY) == {"positivity": want, "decrease": want}


@pytest.mark.parametrize("holds", [True, False])
@pytest.mark.parametrize("c", SCALES)
def test_platoon_verdicts_invariant_to_the_units_of_the_state(holds, c):
    case = platoon_case(1, holds)
    want = Status.VERIFIED if holds else Status.VIOLATED
    assert _statuses(scale_state(case.certificate, c), **MILP_ONLY) == {"positivity": want, "decrease": want}


@pytest.mark.parametrize("s", [1e-8, 1e-7, 1e-4])
def test_issue_15_table_just_violated_n2_is_never_verified(s):
    """The issue's table: at s = 1e-7 both conditions used to be reported verified."""
    case = platoon_case(2, holds=False)
    cert = scale_v(case.certificate, s)
    report = verify_certificate(cert, VerifyOptions.of(mode="worst", **MILP_ONLY))
    assert not report.verified
    for name, r in report.conditions.items():
        assert r.status is Status.VIOLATED, (name, r)
        x = np.asarray(r.counterexample)
        assert r.max_violation == pytest.approx(float(Problem.from_certificate(cert).violation(name, x)[0]))
    # the worst violations are s times the unscaled ones (0.0102 and 8.1e-3 at s = 1)
    ref = verify_certificate(case.certificate, VerifyOptions.of(mode="worst", **MILP_ONLY))
    for name in ("positivity", "decrease"):
        assert report.conditions[name].max_violation == pytest.approx(s * ref.conditions[name].max_violation,
                                                                      rel=1e-6)


@pytest.mark.parametrize("s", SCALES)
def test_scalar_worst_value_scales_with_v(s):
    """x+ = 0.9 x + 0.2 u, u = 0.5 x, V = 2 |x|: the worst decrease violation in closed form, times s."""
    cert, worst = scalar_case(0.9, 0.2, 0.5, 2.0, eps2=0.05)
    assert worst > 0
    report = verify_certificate(scale_v(cert, s), VerifyOptions.of(conditions=("decrease",), mode="worst", **MILP_ONLY))
    r = report.conditions["decrease"]
    assert r.status is Status.VIOLATED
    assert r.max_violation == pytest.approx(s * worst, rel=1e-6)
    held, _ = scalar_case(0.9, 0.2, -0.5, 2.0, eps2=0.05)  # |a + b k| = 0.8: holds
    assert _statuses(scale_v(held, s), conditions=("decrease",), **MILP_ONLY) == {"decrease": Status.VERIFIED}


def test_tolerance_is_relative_to_the_scale_of_v():
    case = platoon_case(1, holds=True)
    base = verify_certificate(case.certificate, VerifyOptions.of(**MILP_ONLY))
    small = verify_certificate(scale_v(case.certificate, 2.0**-30), VerifyOptions.of(**MILP_ONLY))
    for name in ("positivity", "decrease"):
        a, b = base.conditions[name], small.conditions[name]
        assert b.scale == a.scale * 2.0**-30
        assert b.tolerance == a.tolerance * 2.0**-30 and a.tolerance == 1e-6 * a.scale


def _random_certs():
    certs = [random_certificate(7, v_bias=True, box=3.0), random_certificate(8, system=LINEAR_2D, box=0.01)]
    certs.append(load_certificate(DATA / "worst-mode-t05.json"))
    certs.append(load_certificate(DATA / "worst-mode-r17.json"))
    return certs


@pytest.mark.parametrize("cert", _random_certs(), ids=["platoon-bias", "linear", "t05", "r17"])
@pytest.mark.parametrize("s", [1e-8, 3e-5, 1.0, 7e2, 1e6])
def test_normalised_problem_is_the_same_problem(cert, s):
    """The normalised certificate's violations at y are exactly ``v_scale`` times the original's at
    ``x_scale * y`` (bit for bit: powers of two), and the units put the box and V near 1."""
    problem = Problem.from_certificate(scale_v(cert, s))
    units, normal = normalised(problem)
    assert units == choose_units(problem)
    assert 0.5 <= np.max(np.maximum(np.abs(normal.lower), np.abs(normal.upper))) <= 2.0
    Y = scale_points(normal)
    for name in ("positivity", "decrease"):
        got = problem.violation(name, Y * units.x_scale)
        assert np.array_equal(got, units.v_scale * normal.violation(name, Y)), name
    v = np.abs(normal.V(Y))
    assert 0.5 <= max(v.max(), normal.eps1 * np.abs(Y).sum(axis=1).max()) <= 2.0


def test_units_refuse_an_inexact_change():
    case = platoon_case(1, holds=True)
    with pytest.raises(ValueError, match="not exact"):
        normalise(Problem.from_certificate(case.certificate), Units(1.0, 2.0**1023))  # eps1, V: subnormal


def test_power_of_two():
    assert power_of_two(1.0) == 1.0 and power_of_two(3.0) == 4.0 and power_of_two(0.7) == 0.5
    assert power_of_two(0.0) == 1.0 and power_of_two(float("nan")) == 1.0


@pytest.mark.slow
@pytest.mark.parametrize("s", [1e-6, 1.0, 1e6])
def test_trainer_checkpoint_verdict_does_not_drift_with_units(s):
    """A certificate exported by the trainer (checkpoints/platoon_n1.json) gets the same verdict whatever
    the units its V ends up in."""
    cert = load_certificate(ROOT / "checkpoints" / "platoon_n1.json")
    statuses = _statuses(scale_v(cert, s), time_limit_s=120)
    assert statuses == {"positivity": Status.VERIFIED, "decrease": Status.VERIFIED}
