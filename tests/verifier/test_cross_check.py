"""Independent evidence: native vs CVXPY formulation, dense sampling, a brute-force grid in 2-D."""

from __future__ import annotations

import numpy as np
import pytest

from tests.verifier.factories import LINEAR_2D, random_certificate
from verifier.compiled.problem import Problem
from verifier.options import VerifyOptions
from verifier.results import Status
from verifier.solvers.crosscheck_cvxpy import solve_with_cvxpy
from verifier.verify import verify_certificate

CASES = [
    dict(seed=1),
    dict(seed=2, c_bias=False),
    dict(seed=3, v_bias=True, clamp=0.2),
    dict(seed=4, system=LINEAR_2D),
    dict(seed=5, system={"kind": "platoon", "vehicles": 2, "dt": 0.1}, hidden=3),
    dict(seed=6, mirror=True, c_bias=False),
    dict(seed=7, mirror=True, system={"kind": "platoon", "vehicles": 2, "dt": 0.1}),
]


@pytest.mark.slow
@pytest.mark.parametrize("kwargs", CASES, ids=lambda k: f"seed{k['seed']}")
@pytest.mark.parametrize("condition", ["positivity", "decrease"])
def test_native_and_cvxpy_agree_on_random_networks(kwargs, condition):
    cert = random_certificate(**kwargs)
    ref = solve_with_cvxpy(cert, condition)
    assert ref.status == "optimal"
    res = verify_certificate(
        cert, VerifyOptions.of(conditions=(condition,), mode="worst", split="none", cutoff=False,
                            reductions=False)
    ).conditions[condition]
    assert res.upper_bound == pytest.approx(ref.value, abs=1e-6)
    if ref.value > 1e-6:
        assert res.status is Status.VIOLATED
        assert res.max_violation == pytest.approx(ref.value, abs=1e-6)
    # the CVXPY maximiser, re-evaluated, is a real point of the same value
    assert Problem.from_certificate(cert).violation(condition, ref.x)[0] == pytest.approx(ref.value, abs=1e-6)


SPLIT_CASES = [(split, kwargs) for kwargs in CASES for split in ("none", "faces", "auto")
               if split == "auto" or kwargs["seed"] <= 4]
"""The default plan (``auto``, which races the other two) on every case; each plan alone on the first four
(the platoon, mirror and biased cases 5-7 take 1.5 s per plan)."""


@pytest.mark.slow
@pytest.mark.parametrize(("split", "kwargs"), SPLIT_CASES,
                         ids=lambda v: v if isinstance(v, str) else f"seed{v['seed']}")
@pytest.mark.parametrize("condition", ["positivity", "decrease"])
def test_no_sampled_point_beats_a_proven_bound(kwargs, condition, split, rng):
    cert = random_certificate(**kwargs)
    res = verify_certificate(cert, VerifyOptions.of(conditions=(condition,), mode="worst", split=split)).conditions[
        condition
    ]
    lo, hi = cert.region.arrays()
    X = rng.uniform(lo, hi, size=(20000, lo.shape[0]))
    sampled = Problem.from_certificate(cert).violation(condition, X).max()
    assert res.upper_bound is not None
    assert sampled <= res.upper_bound + 1e-9
    if res.status is Status.VERIFIED:
        assert sampled <= res.tolerance
    else:
        assert res.status is Status.VIOLATED and res.max_violation >= sampled - 1e-9


@pytest.mark.slow
@pytest.mark.parametrize("seed", [21, 22, 23])
@pytest.mark.parametrize("condition", ["positivity", "decrease"])
def test_brute_force_grid_in_two_dimensions(seed, condition):
    """N = 1 (a 2-D state): a 301 x 301 grid never beats the proven worst case, and comes close to it."""
    cert = random_certificate(seed, hidden=5, c_bias=seed % 2 == 0)
    res = verify_certificate(cert, VerifyOptions.of(conditions=(condition,), mode="worst")).conditions[condition]
    g = np.linspace(-1.0, 1.0, 301)
    X = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    grid_max = Problem.from_certificate(cert).violation(condition, X).max()
    assert grid_max <= res.upper_bound + 1e-9
    if res.status is Status.VIOLATED:
        # the violation is piecewise linear with modest slopes: the grid (step 0.0067) gets close
        assert res.max_violation - grid_max < 0.05 * max(abs(res.max_violation), 1.0)
    else:
        assert res.status is Status.VERIFIED and grid_max <= res.tolerance


def test_a_verified_random_certificate_exists_in_the_suite():
    """Guard against a suite that only ever sees violations: a contractive known-safe random case."""
    from verifier.model.known_cases import platoon_case

    report = verify_certificate(platoon_case(1, True).certificate, VerifyOptions.of(mode="worst"))
    assert report.verified
