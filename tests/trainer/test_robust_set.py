"""trainer.robust_set (issue 30): the robust invariant polytope, checked by sampling against its definition."""

from __future__ import annotations

import numpy as np
import pytest

from trainer.robust_set import RobustSetConfig, certificate, half_widths, robust_forms, start_scale_of
from verifier.compiled.linear import closed_loop_matrix
from verifier.compiled.problem import Problem


@pytest.mark.parametrize("vehicles", [1, 2])
def test_the_polytope_is_robustly_invariant_and_contractive(vehicles: int) -> None:
    config = RobustSetConfig(vehicles=vehicles, a_max=1.0, gains=(1.0, 2.0))
    C = robust_forms(config)
    b = half_widths(config)
    M = closed_loop_matrix(vehicles, config.dt, config.gains)
    rng = np.random.default_rng(0)
    X = rng.uniform(-b, b, size=(200000, 2 * vehicles))
    V = np.abs(X @ C.T).max(axis=1)
    X, V = X[V <= 1.0], V[V <= 1.0]
    X = X / V.max()  # towards the boundary
    assert len(X) > 1000
    k = np.asarray(config.gains)
    assert np.abs(X.reshape(len(X), vehicles, 2) @ k).max() <= config.u_max  # the clamp is off on P
    V = np.abs(X @ C.T).max(axis=1)
    for a0 in (-1.0, -0.3, 0.0, 0.7, 1.0):
        nxt = X @ M.T
        nxt[:, 1] += config.dt * a0
        Vn = np.abs(nxt @ C.T).max(axis=1)
        assert Vn.max() <= 1.0 - config.margin + 1e-12
        if a0 == 0.0:
            assert np.all(Vn <= config.lam * V + 1e-12)
    assert np.all(np.abs(X) <= b)
    s = start_scale_of(C, config)
    corner = s * b * rng.choice([-1.0, 1.0], size=(64, 2 * vehicles))
    assert np.abs(corner @ C.T).max() <= 1.0 + 1e-12


def test_the_certificate_carries_the_leader_bound() -> None:
    config = RobustSetConfig(vehicles=1, a_max=0.5, headway=5.0, min_gap=0.5)
    cert = certificate(robust_forms(config), config)
    assert cert.system.leader_accel_max == 0.5 and cert.system.headway == 5.0 and cert.claim.rho == 1.0
    assert Problem.from_certificate(cert).disturbance is not None


def test_no_polytope_for_too_large_a_leader() -> None:
    with pytest.raises(ValueError, match="no robust invariant set"):
        robust_forms(RobustSetConfig(vehicles=1, a_max=50.0))
