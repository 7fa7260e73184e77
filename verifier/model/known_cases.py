"""Certificates whose answer is known in closed form (used by the tests and the benchmarks).

A linear controller ``u = K x`` and an l1-norm Lyapunov function ``V(x) = ||T x||_1`` are both exact
leaky-ReLU networks (slope a):

* ``(sigma(z) - sigma(-z)) / (1 + a) = z``  and  ``(sigma(z) + sigma(-z)) / (1 - a) = |z|``.

With ``M = A + B K`` (the clamp inactive on the box) and ``w = T x``:

* decrease holds on any box around 0 iff ``||T M T^-1||_1 <= 1 - eps2`` (induced l1 norm, the max
  absolute column sum), since ``max_w ||T M T^-1 w||_1 / ||w||_1`` is attained along a unit vector;
* positivity holds iff ``eps1 <= 1 / ||T^-1||_1``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from verifier.compiled.linear import PAPER_GAINS, closed_loop_matrix, induced_l1, jordan_basis, linear_network_weights
from verifier.model.certificate import Certificate

__all__ = ["KnownCase", "induced_l1", "platoon_case", "platoon_closed_loop", "platoon_lyapunov_transform",
           "scalar_case"]


def l1_lyapunov_layers(T: np.ndarray, negative_slope: float, copies: int = 1) -> list[dict]:
    """Layers of ``V(x) = ||T x||_1`` (no biases): hidden ``[T; -T]`` (``copies`` times, each scaled by
    ``1/copies``: the same function with more neurons), output ``1/(1-a)``."""
    k = T.shape[0]
    hidden = np.vstack([T, -T] * copies) / copies
    return [
        {"weight": hidden.tolist(), "bias": None},
        {"weight": [[1.0 / (1.0 - negative_slope)] * (2 * k * copies)], "bias": None},
    ]


def linear_controller_layers(K: np.ndarray, negative_slope: float, copies: int = 1) -> list[dict]:
    """Layers of ``u = K x`` (no biases, one hidden layer; see ``verifier.compiled.linear.linear_network_weights``)."""
    return [{"weight": W.tolist(), "bias": None} for W in linear_network_weights(K, negative_slope, copies=copies)]


def platoon_closed_loop(vehicles: int, dt: float, k: tuple[float, float] = PAPER_GAINS) -> np.ndarray:
    """``A_bar + B_bar K_bar`` of the platoon with ``u_i = k^T x_i`` (the sign of eq. 5's B_bar)."""
    return closed_loop_matrix(vehicles, dt, k)


def platoon_lyapunov_transform(vehicles: int, dt: float, k: tuple[float, float] = PAPER_GAINS,
                               coupling: float = 0.05, jordan_eps: float = 0.02) -> np.ndarray:
    """A T with small ``||T M T^-1||_1`` for the platoon loop M (block lower-triangular, diagonal blocks
    ``A - B k^T``): the real Jordan basis of each block scaled by ``jordan_eps``, vehicle i by
    ``coupling^i`` to damp the sub-diagonal coupling, then normalised (geometric-mean column norm 1)."""
    T0 = np.linalg.inv(jordan_basis(platoon_closed_loop(1, dt, k), jordan_eps))
    T = np.kron(np.diag(coupling ** np.arange(vehicles, dtype=float)), T0)
    # scale so that the geometric mean of T's column norms is 1: V's values (and violations) stay far
    # above the verifier's tolerance for every vehicle's directions as N grows (a constant factor
    # changes neither the decrease rate nor the positivity ratio's sign)
    return T / np.exp(np.mean(np.log(np.abs(T).sum(axis=0))))


@dataclass(frozen=True)
class KnownCase:
    """A certificate and the verdicts it must get: ``expected[condition]`` is True if it holds."""

    name: str
    certificate: Certificate
    expected: dict[str, bool]
    decrease_rate: float  # ||T M T^-1||_1
    positivity_limit: float  # 1 / ||T^-1||_1


def platoon_case(vehicles: int, holds: bool, box: float = 0.5, dt: float = 0.1, negative_slope: float = 0.1,
                 margin: float = 2e-3, clamp: float = 100.0, v_copies: int = 1, c_copies: int = 1,
                 coupling: float = 0.05) -> KnownCase:
    """A platoon with ``u_i = k^T x_i`` and ``V = ||T x||_1``; eps2 sits ``margin`` on the side ``holds``.

    ``clamp`` bounds u (m/s^2); it is chosen inactive on the box so the closed form applies.  V has
    ``4 N v_copies`` hidden neurons, the controller ``2 c_copies`` (same functions, more binaries).
    ``coupling``: vehicle i's block of T is weighted ``coupling^i`` (V's values spread over
    ``coupling^(N-1)``; see ``platoon_lyapunov_transform``).
    """
    T = platoon_lyapunov_transform(vehicles, dt, coupling=coupling)
    M = platoon_closed_loop(vehicles, dt)
    rate = induced_l1(T @ M @ np.linalg.inv(T))
    pos_limit = 1.0 / induced_l1(np.linalg.inv(T))
    eps2 = (1.0 - rate) - margin if holds else (1.0 - rate) + margin
    eps1 = pos_limit * (0.5 if holds else 1.5)
    doc = {
        "format": "lyapcert/v1",
        "system": {"kind": "platoon", "vehicles": vehicles, "dt": dt},
        "lyapunov": {"activation": {"kind": "leaky_relu", "negative_slope": negative_slope},
                     "layers": l1_lyapunov_layers(T, negative_slope, v_copies)},
        "controller": {"activation": {"kind": "leaky_relu", "negative_slope": negative_slope},
                       "layers": linear_controller_layers(np.asarray([PAPER_GAINS]), negative_slope, c_copies),
                       "output_bounds": {"lower": [-clamp], "upper": [clamp]}},
        "region": {"lower": [-box] * (2 * vehicles), "upper": [box] * (2 * vehicles)},
        "eps1": eps1, "eps2": eps2,
    }
    name = f"platoon-N{vehicles}-{'holds' if holds else 'fails'}"
    if v_copies > 1 or c_copies > 1:
        name += f"-V{4 * vehicles * v_copies}-pi{2 * c_copies}"
    if coupling != 0.05:
        name += f"-coupling{coupling:g}"
    return KnownCase(name, Certificate.model_validate(doc), {"positivity": holds, "decrease": holds}, rate,
                     pos_limit)


def scalar_case(a: float, b: float, k: float, c: float, eps2: float, lower: float = -1.0, upper: float = 1.0,
                negative_slope: float = 0.1) -> tuple[Certificate, float]:
    """1-D linear system ``x+ = a x + b u``, ``u = k x``, ``V = c |x|``; returns the certificate and the
    exact max of the decrease violation ``c (|a + b k| - 1 + eps2) max(-lower, upper)`` (0 if negative)."""
    doc = {
        "system": {"kind": "linear", "A": [[a]], "B": [[b]]},
        "lyapunov": {"activation": {"negative_slope": negative_slope},
                     "layers": l1_lyapunov_layers(np.array([[c]]), negative_slope)},
        "controller": {"activation": {"negative_slope": negative_slope},
                       "layers": linear_controller_layers(np.array([[k]]), negative_slope)},
        "region": {"lower": [lower], "upper": [upper]},
        "eps1": 0.0, "eps2": eps2,
    }
    worst = c * (abs(a + b * k) - 1.0 + eps2) * max(-lower, upper)
    return Certificate.model_validate(doc), max(worst, 0.0)


# ---- separable twins (compositional proofs, verifier.strategies.compositional.milps)
# ------------------------------------

def vehicle_loop(dt: float, k: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """One follower with ``u = k^T x``: ``z' = M z + E y`` with ``M = A - B k^T`` (own) and ``E = B k^T``
    (the predecessor's control), paper eq. 5 for one vehicle."""
    A = np.array([[1.0, dt], [0.0, 1.0]])
    Bk = np.array([[0.0], [dt]]) @ np.asarray(k, dtype=np.float64)[None, :]
    return A - Bk, Bk


def modal_transform(dt: float, k: tuple[float, float]) -> np.ndarray:
    """``T = V^-1`` for the eigenvectors V (unit columns, real eigenvalues, slow mode first) of M."""
    M, _ = vehicle_loop(dt, k)
    lam, vecs = np.linalg.eig(M)
    if np.iscomplexobj(lam) and np.abs(lam.imag).max() > 1e-12:
        raise ValueError(f"complex closed-loop eigenvalues {lam} for k = {k}")
    order = np.argsort(-np.abs(lam.real))
    return np.linalg.inv(np.real(vecs[:, order]))


def separable_document(vehicles: int, P_w: np.ndarray, P_h: np.ndarray, weights: np.ndarray,
                       k: tuple[float, float], box: tuple[list[float], list[float]] | float,
                       eps1: float, eps2: float, dt: float = 0.1, clamp: float | None = 100.0,
                       slope: float = 0.0) -> dict:
    """A separable certificate document: ``W = ||P_w z||_1``, ``h = ||P_h z||_1``, ``u = k^T z`` (one
    linear layer), clamp +-``clamp`` (None: none), region: ``box`` per vehicle (a half-width, or
    ``(lower, upper)`` of vehicle 1 then of the others, each of length 2)."""
    act = {"kind": "leaky_relu", "negative_slope": slope}
    if isinstance(box, float | int):
        first = rest = ([-float(box)] * 2, [float(box)] * 2)
    else:
        first, rest = (box[0][:2], box[1][:2]), (box[0][2:], box[1][2:])
    lower = list(first[0]) + list(rest[0]) * (vehicles - 1)
    upper = list(first[1]) + list(rest[1]) * (vehicles - 1)
    controller: dict = {"activation": act, "layers": [{"weight": [list(map(float, k))], "bias": None}]}
    if clamp is not None:
        controller["output_bounds"] = {"lower": [-clamp], "upper": [clamp]}
    return {
        "format": "lyapcert/v1",
        "system": {"kind": "platoon", "vehicles": vehicles, "dt": dt},
        "lyapunov": {"kind": "separable", "activation": act, "layers": l1_lyapunov_layers(P_w, slope),
                     "weights": [float(c) for c in weights],
                     "supply": {"activation": act, "layers": l1_lyapunov_layers(P_h, slope)}},
        "controller": controller,
        "region": {"lower": lower, "upper": upper},
        "eps1": eps1, "eps2": eps2,
    }


@dataclass(frozen=True)
class SeparableCase:
    """A separable twin: ``W = ||P z||_1``, ``h = s W`` with ``s = ||P E P^-1||_1``, linear controller.

    The pair condition holds on any box around 0 iff ``a + q s <= 1 - eps2`` (``a = ||P M P^-1||_1``): by
    the triangle inequality, and with y = 0 along the worst column of ``P M P^-1`` for the converse.
    ``q_limit = (1 - eps2 - a) / s``; ``point``: a constructed state (2N,) that violates the claim (or
    the failing pair condition, ``pair_point`` = (y, z)), None when it holds.
    """

    name: str
    certificate: Certificate
    expected: dict[str, bool]
    q: float
    q_limit: float
    point: np.ndarray | None
    pair_point: np.ndarray | None


def separable_case(vehicles: int, kind: str = "holds", k: tuple[float, float] = (1.2, 8.0), dt: float = 0.1,
                   box: float = 0.3, eps2: float = 0.005, margin: float = 0.02) -> SeparableCase:
    """Twins of ``platoon_case``: ``holds`` (q = (1 - margin) q_limit), ``pair-fails`` (q = (1 + margin)
    q_limit: the pair condition fails at (0, z), the claim may still hold), ``decrease-fails`` (eps2 above
    1 - a, q = 0.5: vehicle N alone along the worst direction violates the claim), ``positivity-fails``
    (eps1 = c_N / ||P^-1||_1 + 1e-4: vehicle N alone along the worst column of P^-1)."""
    M, E = vehicle_loop(dt, k)
    P = modal_transform(dt, k)
    Pinv = np.linalg.inv(P)
    a = induced_l1(P @ M @ Pinv)
    s = induced_l1(P @ E @ Pinv)
    eps2_used = eps2 if kind != "decrease-fails" else (1.0 - a) + 0.01
    q_limit = (1.0 - eps2 - a) / s
    q = q_limit * (1.0 + margin if kind == "pair-fails" else 1.0 - margin)
    if kind == "decrease-fails":  # fails for every q >= 0: a milder decay keeps V's values far above tol
        q = 0.5
    c = q ** np.arange(vehicles, dtype=float)
    pos_limit = float(c.min()) / induced_l1(Pinv)
    # failing: 1e-4 above the limit, so the violation (1e-4 ||x||_1) stays far above the tolerance
    eps1 = pos_limit + 1e-4 if kind == "positivity-fails" else 0.5 * pos_limit
    doc = separable_document(vehicles, P, s * P, c, k, box, eps1, eps2_used, dt)
    cert = Certificate.model_validate(doc)
    expected = {"positivity": kind != "positivity-fails", "decrease": kind not in ("decrease-fails",)}
    point = pair_point = None
    j_m = int(np.abs(P @ M @ Pinv).sum(axis=0).argmax())
    z_m = Pinv[:, j_m] * box / np.abs(Pinv[:, j_m]).max()
    if kind == "pair-fails":
        pair_point = np.concatenate([np.zeros(2), z_m])
    elif kind == "decrease-fails":
        point = np.zeros(2 * vehicles)
        point[-2:] = z_m
    elif kind == "positivity-fails":
        j = int(np.abs(Pinv).sum(axis=0).argmax())
        point = np.zeros(2 * vehicles)
        point[-2:] = Pinv[:, j] * box / np.abs(Pinv[:, j]).max()
    return SeparableCase(f"separable-N{vehicles}-{kind}", cert, expected, q, q_limit, point, pair_point)
