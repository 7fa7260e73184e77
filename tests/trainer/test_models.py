"""Torch networks, dynamics and export agree with the verifier's float64 forward passes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from trainer.config import LossConfig
from trainer.learning.losses import decrease_violation as tdec
from trainer.learning.losses import lyapunov_loss
from trainer.learning.losses import positivity_violation as tpos
from trainer.model.dynamics import PlatoonDynamics
from trainer.model.export import load_networks, to_certificate
from trainer.model.linear_init import l1_lyapunov, lyapunov_layers
from trainer.model.models import DTYPE, ControllerNet, L1LyapunovNet, LyapunovNet
from verifier.compiled.linear import platoon_matrices
from verifier.compiled.problem import Problem
from verifier.model.certificate_io import certificate_to_json, parse_certificate


def _nets(N, bias, seed=0):
    torch.manual_seed(seed)
    V = LyapunovNet(2 * N, 8, 0.1)
    pi = ControllerNet(8, 0.1, bias=bias, u_max=3.0)
    with torch.no_grad():  # large enough weights that the clamp is active somewhere
        for p in pi.parameters():
            p.mul_(4.0)
    return V, pi


@pytest.mark.parametrize("N", [1, 2, 3])
def test_torch_matrices_are_the_verifiers(N):
    dyn = PlatoonDynamics(N, 0.1)
    A, B = platoon_matrices(N, 0.1)
    np.testing.assert_array_equal(dyn.A.numpy(), A)
    np.testing.assert_array_equal(dyn.B.numpy(), B)


@pytest.mark.parametrize(("N", "bias"), [(1, True), (2, False), (3, True)])
def test_torch_closed_loop_matches_forward_py(N, bias):
    V, pi = _nets(N, bias)
    dyn = PlatoonDynamics(N, 0.1)
    lo, hi = -np.ones(2 * N), np.ones(2 * N)
    cert = to_certificate(V, pi, N, 0.1, lo, hi, 0.01, 0.01)
    X = np.random.default_rng(0).uniform(-1, 1, size=(300, 2 * N))
    x = torch.as_tensor(X, dtype=DTYPE)
    with torch.no_grad():
        u = dyn.controls(pi, x).numpy()
        assert np.abs(u).max() == pytest.approx(3.0)  # the clamp is exercised
        problem = Problem.from_certificate(cert)
        np.testing.assert_allclose(u, problem.u(X), atol=1e-12)
        np.testing.assert_allclose(dyn.closed_loop(pi, x).numpy(), problem.f(X), atol=1e-12)
        np.testing.assert_allclose(V(x).numpy(), problem.V(X), atol=1e-12)
        np.testing.assert_allclose(tpos(V, x, 0.01).numpy(), problem.positivity_violation(X), atol=1e-12)
        np.testing.assert_allclose(tdec(V, pi, dyn, x, 0.01).numpy(), problem.decrease_violation(X), atol=1e-12)


def test_exported_controller_is_zero_at_the_origin_exactly():
    V, pi = _nets(2, bias=True, seed=3)
    with torch.no_grad():
        for layer in pi.layers:
            layer.bias.uniform_(-0.7, 0.7)
    cert = to_certificate(V, pi, 2, 0.1, -np.ones(4), np.ones(4), 0.01, 0.01)
    assert Problem.from_certificate(cert).u(np.zeros(4)).tolist() == [[0.0, 0.0]]
    assert cert.lyapunov.has_bias is False
    assert cert.controller.output_bounds.upper == [3.0]


@pytest.mark.slow
def test_certificate_round_trips_through_json_and_back_into_models():
    V, pi = _nets(2, bias=False)
    cert = to_certificate(V, pi, 2, 0.1, -np.ones(4), np.ones(4), 0.01, 0.02, metadata={"seed": 1})
    again = parse_certificate(__import__("json").loads(certificate_to_json(cert)))
    assert again == cert
    V2, pi2 = _nets(2, bias=False, seed=9)
    load_networks(again, V2, pi2)
    x = torch.randn(20, 4, dtype=DTYPE)
    with torch.no_grad():
        torch.testing.assert_close(V2(x), V(x))
        torch.testing.assert_close(pi2(x[:, :2]), pi(x[:, :2]))


@pytest.mark.slow
def test_l1_lyapunov_keeps_its_structure_through_training_and_export():
    lin = l1_lyapunov(2, 0.1)
    V = L1LyapunovNet(4, 8, 0.1)
    V.set_weights(lyapunov_layers(lin.T, 8, 0.1))
    pi = ControllerNet(8, 0.1, bias=False, u_max=3.0)
    opt = torch.optim.Adam(V.parameters(), lr=0.05)
    x = torch.empty(64, 4, dtype=DTYPE).uniform_(-1, 1)
    for _ in range(3):
        opt.zero_grad()
        lyapunov_loss(V, pi, PlatoonDynamics(2, 0.1), x, 0.5, 0.01, LossConfig()).backward()
        assert V.T.grad is not None and V.T.grad.abs().sum() > 0
        opt.step()
    T = V.T.detach().numpy()
    assert not np.allclose(T, lin.T)
    cert = to_certificate(V, pi, 2, 0.1, -np.ones(4), np.ones(4), 0.01, 0.01)
    X = x.numpy()
    np.testing.assert_allclose(Problem.from_certificate(cert).V(X), np.abs(X @ T.T).sum(axis=1), rtol=1e-12)
    W1 = np.asarray(cert.lyapunov.layers[0].weight)
    np.testing.assert_array_equal(W1[:4], -W1[4:])
    V2 = L1LyapunovNet(4, 8, 0.1)
    load_networks(cert, V2, pi)
    torch.testing.assert_close(V2.T, V.T)
