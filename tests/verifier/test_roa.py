"""The region of attraction's rho: a lower bound on min V over the box boundary, with the solver's
tolerance taken off, checked against V sampled on the faces (independent evidence)."""

from __future__ import annotations

import numpy as np
import pytest

from verifier.claims.roa import min_lyapunov_on_box, region_of_attraction
from verifier.compiled.problem import Problem
from verifier.encoding.splitting import slab_boxes
from verifier.model.known_cases import platoon_case
from verifier.options import VerifyOptions


@pytest.mark.parametrize("vehicles", [1, 2])
def test_rho_is_below_every_sampled_boundary_value_by_the_tolerance(vehicles):
    problem = Problem.from_certificate(platoon_case(vehicles, holds=True).certificate)
    options = VerifyOptions()
    roa = region_of_attraction(problem, options)
    assert roa is not None and roa.rho > 0
    faces = slab_boxes(problem.lower, problem.upper, 1.0)
    face_min = min(min_lyapunov_on_box(problem, lo, hi, options) for lo, hi in faces)
    assert roa.rho == pytest.approx(face_min - options.claim.tolerance, abs=1e-15)
    rng = np.random.default_rng(1)
    sampled = min(float(problem.V(rng.uniform(lo, hi, size=(4000, lo.shape[0]))).min()) for lo, hi in faces)
    assert roa.rho <= sampled - 0.5 * options.claim.tolerance
