"""The homogeneity reductions: premises checked soundly, plans chosen honestly, verdicts unchanged."""

from __future__ import annotations

import numpy as np
import pytest

from tests.verifier.factories import random_certificate
from verifier.compiled.problem import CompiledNetwork, Problem
from verifier.encoding.splitting import homogeneous_scale, plan_split, slab_boxes, split_box
from verifier.model.known_cases import platoon_case
from verifier.options import VerifyOptions
from verifier.results import Status
from verifier.verify import verify_certificate


def test_bias_free_unclamped_loop_reduces_to_faces():
    cert = platoon_case(2, True).certificate
    plan = plan_split(Problem.from_certificate(cert), "decrease", "lp", True)
    assert plan.kind == "faces" and len(plan.boxes) == 8
    assert plan_split(Problem.from_certificate(cert), "positivity", "lp", True).kind == "faces"


def test_biased_lyapunov_is_never_split():
    cert = random_certificate(1, v_bias=True)
    for cond in ("positivity", "decrease"):
        assert plan_split(Problem.from_certificate(cert), cond, "lp", True).kind == "whole"


@pytest.mark.parametrize("seed", range(6))
def test_homogeneous_scale_is_sound(seed, rng):
    """On s * region the controller must satisfy pi(t x) = t pi(x) (sampled check of the premises)."""
    cert = random_certificate(seed, c_bias=seed % 2 == 0, clamp=0.3 + 0.2 * seed)
    s = homogeneous_scale(Problem.from_certificate(cert), "lp")
    if s == 0.0:
        return
    lo, hi = cert.region.arrays()
    X = rng.uniform(s * lo, s * hi, size=(5000, 2))
    t = rng.uniform(0, 1, size=(5000, 1))
    pi = CompiledNetwork.from_model(cert.controller)
    assert np.allclose(pi(t * X), t * pi(X), atol=1e-12)


def test_pi_of_zero_nonzero_means_no_hole():
    cert = random_certificate(3, c_bias=True)
    assert CompiledNetwork.from_model(cert.controller)(np.zeros(2))[0, 0] != 0.0
    assert homogeneous_scale(Problem.from_certificate(cert), "lp") == 0.0
    assert plan_split(Problem.from_certificate(cert), "decrease", "lp", True).kind == "whole"


def test_slabs_cover_the_region_outside_the_hole(rng):
    lo, hi = np.array([-1.0, -2.0, 0.0]), np.array([1.0, 0.5, 3.0])
    boxes = slab_boxes(lo, hi, 0.4)
    X = rng.uniform(lo, hi, size=(20000, 3))
    in_hole = np.all((0.4 * lo <= X) & (0.4 * hi >= X), axis=1)  # handled by homogeneity
    covered = np.zeros(len(X), bool)
    for blo, bhi in boxes:
        covered |= np.all((blo <= X) & (bhi >= X), axis=1)
    assert np.all(covered | in_hole)
    assert len(boxes) == 5  # the face x_3 = 0 has a zero bound and is not needed


# 32: the decrease reduced to the faces (homogeneous on the whole region), the worst point from the MILP;
# 33: slabs around a homogeneous hole, a point from the attack.  (31 and 34 took those same paths.)
@pytest.mark.slow
@pytest.mark.parametrize("seed", [32, 33])
def test_split_and_whole_box_agree_on_worst_violation(seed):
    cert = random_certificate(seed, c_bias=False, clamp=5.0, hidden=4)
    for cond in ("positivity", "decrease"):
        a = verify_certificate(cert, VerifyOptions.of(conditions=(cond,), mode="worst", split="faces")).conditions[cond]
        b = verify_certificate(cert, VerifyOptions.of(conditions=(cond,), mode="worst", split="none")).conditions[cond]
        assert a.status == b.status
        if a.status is Status.VIOLATED:
            assert a.max_violation == pytest.approx(b.max_violation, abs=1e-6)
            at = Problem.from_certificate(cert).violation(cond, np.array(a.counterexample))[0]
            assert at == pytest.approx(a.max_violation)


def test_split_box_halves_cover_the_parent():

    cert = platoon_case(2, True).certificate
    lo, hi = cert.region.arrays()
    lo[1] = hi[1] = 0.5  # a face: the fixed coordinate is never split
    (alo, ahi), (blo, bhi) = split_box(Problem.from_certificate(cert), lo, hi)
    k = int(np.flatnonzero(ahi != hi)[0])
    assert k != 1 and ahi[k] == blo[k] == 0.5 * (lo[k] + hi[k])
    assert np.array_equal(alo, lo) and np.array_equal(bhi, hi)


@pytest.mark.slow
@pytest.mark.parametrize("holds", [True, False])
def test_input_splitting_keeps_the_verdict(holds):
    case = platoon_case(2, holds)
    opts = VerifyOptions.of(conditions=("decrease",), mode="worst", split_after_s=0.01, max_split_depth=2,
                         split="faces")
    res = verify_certificate(case.certificate, opts).conditions["decrease"]
    ref = verify_certificate(case.certificate, VerifyOptions.of(conditions=("decrease",), mode="worst")).conditions[
        "decrease"
    ]
    assert res.status is ref.status
    if holds:
        assert "split in halves" in res.message and res.subproblems > 8
    else:
        assert res.max_violation == pytest.approx(ref.max_violation, abs=1e-9)
