"""Polyhedral Lyapunov functions ``V(x) = max_j |c_j . x|`` as exact bias-free ReLU networks (issue 22).

The gauge of the symmetric polytope ``{x : |C x| <= 1}``: with rows ``c_j`` of ``C`` (shape ``(J, n)``) that
span R^n it is a norm, so positive, positively homogeneous and with level sets of any polytope shape (an
l-infinity box ``max_i |x_i| / b_i`` is ``C = diag(1 / b)``).  The network (``ReLU``, no biases):

* layer 0: ``z = [C; -C] x`` (2J rows), so ``|c_j x| = relu(z_j) + relu(z_{J+j})``;
* then a max tree, one hidden layer per level: ``max(p, q) = relu(p - q) + relu(q)`` (``q >= 0``, so
  ``relu(q) = q``; the verifier's bounds see it stable and give it no binary), an odd value passes as
  ``relu(p)``;
* last layer: the sum of the two neurons of the root.

Every value is exact in float64 up to rounding of the sums.  The MILP pays one binary per ``|c_j x|``
(the mirrored pair shares it) and one per ``relu(p - q)``: about ``2 J`` per copy of V.
"""

from __future__ import annotations

import numpy as np

from verifier.model.certificate import Activation, Layer, Network


def max_abs_layers(C: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """The layers ``(W, 0)`` of ``x -> max_j |C[j] . x|`` (``C`` of shape ``(J, n)``, J >= 1); see the module doc."""
    C = np.asarray(C, dtype=np.float64)
    J, n = C.shape
    layers = [np.vstack([C, -C])]
    # each value: a coefficient row over the previous layer's outputs (all >= 0 after the ReLU)
    values = [np.eye(2 * J)[j] + np.eye(2 * J)[J + j] for j in range(J)]
    width = 2 * J
    while len(values) > 1:
        rows, nxt = [], []
        for k in range(0, len(values) - 1, 2):
            p, q = values[k], values[k + 1]
            rows += [p - q, q]
            nxt.append((len(rows) - 2, len(rows) - 1))
        if len(values) % 2:
            rows.append(values[-1])
            nxt.append((len(rows) - 1,))
        W = np.vstack(rows)
        assert W.shape[1] == width
        layers.append(W)
        width = W.shape[0]
        values = [sum(np.eye(width)[i] for i in group) for group in nxt]
    layers.append(values[0][None, :])
    return [(W, np.zeros(W.shape[0])) for W in layers]


def max_abs_network(C: np.ndarray) -> Network:
    """``V(x) = max_j |C[j] . x|`` as a ``lyapcert/v1`` network (ReLU, bias-free)."""
    return Network(activation=Activation(kind="relu"),
                   layers=[Layer(weight=W.tolist(), bias=None) for W, _ in max_abs_layers(C)])


def max_abs(C: np.ndarray, X: np.ndarray) -> np.ndarray:
    """The reference value ``max_j |C[j] . x|`` at the rows of ``X`` (shape ``(batch, n)``): ``(batch,)``."""
    return np.abs(np.atleast_2d(X) @ np.asarray(C).T).max(axis=1)
