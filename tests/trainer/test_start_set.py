"""trainer.start_set: the contractive start, the certificate it writes, and the fit's losses (issue 22)."""

from __future__ import annotations

import numpy as np
import pytest

from trainer.start_set import StartSetConfig, certificate, contractive_forms, fit, paper_half_widths
from verifier.linear import platoon_matrices
from verifier.polyhedral import max_abs
from verifier.problem import Problem


@pytest.mark.parametrize("vehicles", [1, 2])
def test_contractive_forms_contract_the_unclamped_loop(vehicles):
    config = StartSetConfig(vehicles=vehicles)
    lam = 0.992
    F = contractive_forms(config, lam, directions=20000)
    A, B = platoon_matrices(vehicles, config.dt)
    M = A + B @ np.kron(np.eye(vehicles), np.asarray(config.gains)[None, :])
    X = np.random.default_rng(0).normal(size=(20000, 2 * vehicles))
    assert (max_abs(F, X @ M.T) <= lam * max_abs(F, X) * (1 + 1e-9)).mean() > 0.999
    b = paper_half_widths(vehicles)
    assert (max_abs(F, X) >= (np.abs(X) / b).max(axis=1) - 1e-12).all()  # {V <= 1} lies in the box


def test_the_certificate_carries_the_sublevel_claim():
    config = StartSetConfig(vehicles=2)
    C = contractive_forms(config, 0.992, directions=5000)
    cert = certificate(C, 0.8, config, {"trainer": {"command": "x"}})
    assert cert.claim is not None and cert.claim.rho == 0.8
    problem = Problem.from_certificate(cert)
    X = np.random.default_rng(1).uniform(problem.lower, problem.upper, size=(1000, 4))
    assert np.allclose(problem.V(X), max_abs(C, X))


def test_a_short_fit_lowers_the_start_loss():
    config = StartSetConfig(vehicles=1, steps=30, samples=512)
    C0 = contractive_forms(config, 0.992, directions=5000) / 0.4  # V = 1.64 at the corners of 0.5 * box
    corners = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]]) * paper_half_widths(1)
    target = 0.5
    C = fit(C0, config, target, np.zeros((0, 2)), seed=0)
    assert max_abs(C, target * corners).max() < max_abs(C0, target * corners).max()
