"""Linear forms: exact linear networks, the Jordan basis, the platoon's closed loop."""

from __future__ import annotations

import numpy as np
import pytest

from verifier.compiled.linear import (
    PAPER_GAINS,
    closed_loop_matrix,
    induced_l1,
    jordan_basis,
    linear_network_weights,
    platoon_matrices,
)
from verifier.encoding.operators import network_forward


@pytest.mark.parametrize(("hidden_layers", "width", "copies"), [(1, None, 1), (1, None, 3), (2, 8, 1), (3, 6, 2)])
@pytest.mark.parametrize("slope", [0.0, 0.1, 0.3])
def test_linear_network_is_the_linear_map(hidden_layers, width, copies, slope):
    rng = np.random.default_rng(0)
    K = rng.normal(size=(1, 2)) if copies > 1 else np.array([PAPER_GAINS])
    if width is not None and width < 2 * K.shape[0] * copies:
        width = 2 * K.shape[0] * copies
    Ws = linear_network_weights(K, slope, hidden_layers, width, copies)
    assert len(Ws) == hidden_layers + 1
    X = rng.uniform(-3, 3, size=(300, 2))
    out = network_forward([(W, np.zeros(W.shape[0])) for W in Ws], slope, X)
    np.testing.assert_allclose(out, X @ K.T, atol=1e-12)


def test_too_narrow_is_an_error():
    with pytest.raises(ValueError, match="at least 4 neurons"):
        linear_network_weights(np.eye(2), 0.1, width=3)


def test_jordan_basis_of_the_paper_loop():
    M0 = closed_loop_matrix(1, 0.1, PAPER_GAINS)
    P = jordan_basis(M0, 0.02)
    J = np.linalg.inv(P) @ M0 @ P
    np.testing.assert_allclose(J, [[0.9, 0.02], [0.0, 0.9]], atol=1e-12)


def test_platoon_matrices_couple_neighbours():
    A, B = platoon_matrices(3, 0.1)
    assert A.shape == (6, 6) and B.shape == (6, 3)
    assert B[1, 0] == -0.1 and B[3, 0] == 0.1 and B[3, 1] == -0.1
    assert induced_l1(np.array([[1.0, -2.0], [3.0, 0.5]])) == 4.0
