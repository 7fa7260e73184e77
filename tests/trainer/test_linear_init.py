"""The closed-form start: exact networks, a contracting l1 norm, the critically damped gains."""

from __future__ import annotations

import numpy as np
import pytest

from trainer.model.linear_init import (
    closed_loop_matrix,
    controller_layers,
    critically_damped_gains,
    induced_l1,
    l1_lyapunov,
    lyapunov_layers,
)


def _forward(layers, slope, X):
    Y = X
    for k, W in enumerate(layers):
        Y = Y @ W.T
        if k < len(layers) - 1:
            Y = np.maximum(Y, slope * Y)
    return Y[:, 0]


@pytest.mark.parametrize("slope", [0.0, 0.1, 0.3])
def test_controller_layers_are_the_linear_controller(slope):
    X = np.random.default_rng(0).uniform(-3, 3, size=(200, 2))
    out = _forward(controller_layers((1.0, 2.0), 8, slope), slope, X)
    np.testing.assert_allclose(out, X @ np.array([1.0, 2.0]), atol=1e-12)


@pytest.mark.parametrize("N", [1, 2, 3])
def test_lyapunov_layers_are_the_l1_norm_and_decrease(N):
    lin = l1_lyapunov(N, 0.1)
    assert lin.contraction <= 0.95
    M = closed_loop_matrix(N, 0.1, (1.0, 2.0))
    assert induced_l1(lin.T @ M @ np.linalg.inv(lin.T)) == pytest.approx(lin.contraction)
    X = np.random.default_rng(1).uniform(-1, 1, size=(500, 2 * N))
    V = _forward(lyapunov_layers(lin.T, 4 * N, 0.1), 0.1, X)
    np.testing.assert_allclose(V, np.abs(X @ lin.T.T).sum(axis=1), rtol=1e-12)
    assert np.all(V - lin.positivity * np.abs(X).sum(axis=1) >= -1e-12)
    Vn = _forward(lyapunov_layers(lin.T, 4 * N, 0.1), 0.1, X @ M.T)
    assert np.all(Vn <= lin.contraction * V + 1e-12)


def test_too_few_neurons_for_the_l1_norm_is_an_error():
    with pytest.raises(ValueError, match="--lyapunov-hidden 12"):
        lyapunov_layers(l1_lyapunov(3, 0.1).T, 8, 0.1)


def test_critically_damped_gains():
    assert critically_damped_gains(0.9, 0.1) == pytest.approx((1.0, 2.0))
    k = critically_damped_gains(0.97, 0.1)
    eig = np.linalg.eigvals(closed_loop_matrix(1, 0.1, k))
    np.testing.assert_allclose(eig.real, [0.97, 0.97], atol=1e-6)
