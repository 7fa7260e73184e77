"""Separable certificates whose exact limits are known in closed form (issue 19's audit family).

Built here from numpy alone, not from ``verifier.model.known_cases``: a linear controller ``u = K z`` (clamp
+-100, inactive on the box), ``W(z) = ||T z||_1`` with ``T = diag(1, a) P`` (P modal, anisotropy ``a``),
``c_i = q^(i-1)``, ``h = min(gamma s, 1e11) W`` (s: the coupling's norm, so that gamma = 1 makes the
pair conditions hold for every true claim; a large gamma makes them fail, never the claim).  Then
``V(x) = ||G x||_1`` with ``G = diag(c_i T)`` and the closed loop
is linear, ``x+ = M x``, so on any box around 0:

* positivity ``V >= eps1 ||x||_1`` holds iff ``eps1 <= eps1* = 1 / ||G^-1||_1`` (induced l1 norm);
* decrease ``V(M x) <= (1 - eps2) V(x)`` holds iff ``eps2 <= eps2* = 1 - ||G M G^-1||_1``;

and a false claim is violated at ``x = t G^-1 e_j`` (j the worst column), t scaling it into the box.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DT = 0.1
K = (1.2, 8.0)


def induced_l1(M: np.ndarray) -> float:
    return float(np.abs(M).sum(axis=0).max())


def closed_loop(N: int, k: tuple[float, float] = K, dt: float = DT) -> np.ndarray:
    """The platoon's ``M`` (2N x 2N) under ``u_i = k . x_i``, paper eq. 5."""
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([[0.0], [dt]])
    Kr = np.asarray(k, dtype=np.float64)[None, :]
    M = np.zeros((2 * N, 2 * N))
    for i in range(N):
        M[2 * i: 2 * i + 2, 2 * i: 2 * i + 2] = A - B @ Kr
        if i:
            M[2 * i: 2 * i + 2, 2 * (i - 1): 2 * i] = B @ Kr
    return M


@dataclass(frozen=True)
class LimitCase:
    name: str
    doc: dict
    condition: str
    holds: bool
    witness: np.ndarray  # (2N,), violates the claim when not ``holds``
    G: np.ndarray
    M: np.ndarray
    eps: float
    limit: float


def _l1_layers(T: np.ndarray) -> list[dict]:
    return [{"weight": np.vstack([T, -T]).tolist(), "bias": None}, {"weight": [[1.0] * 4], "bias": None}]


def modal(k: tuple[float, float] = K, dt: float = DT) -> np.ndarray:
    """``P = E^-1`` for the unit eigenvectors E of one follower's loop ``A - B k`` (real eigenvalues)."""
    M = closed_loop(1, k, dt)
    lam, vecs = np.linalg.eig(M)
    return np.linalg.inv(np.real(vecs[:, np.argsort(-np.abs(lam.real))]))


def limit_case(N: int, anisotropy: float, supply: float, condition: str, rel: float, box: float = 0.5
               ) -> LimitCase:
    """``eps = (1 + rel) * eps*`` of ``condition`` (the other eps at half its limit): ``rel > 0`` is false.
    ``T = diag(1, anisotropy) P`` (P modal, so one vehicle's loop is diagonal in W's coordinates) and
    ``q = min(0.9, (1 - rho) / (2 s))`` with ``rho = ||T F T^-1||_1`` and ``s`` the coupling's norm, so that
    ``eps2* > 0`` at every N."""
    T = np.diag([1.0, anisotropy]) @ modal()
    T = T / np.abs(T).max()  # h = 1e11 s W stays within the format's 1e12 magnitude cap
    Ti = np.linalg.inv(T)
    F = closed_loop(1)
    E = closed_loop(2)[2:, :2]
    rho, s = induced_l1(T @ F @ Ti), induced_l1(T @ E @ Ti)
    q = min(0.9, 0.5 * (1.0 - rho) / s)
    c = q ** np.arange(N, dtype=np.float64)
    G = np.zeros((2 * N, 2 * N))
    for i in range(N):
        G[2 * i: 2 * i + 2, 2 * i: 2 * i + 2] = c[i] * T
    M = closed_loop(N)
    Gi = np.linalg.inv(G)
    eps1_star = 1.0 / induced_l1(Gi)
    eps2_star = 1.0 - induced_l1(G @ M @ Gi)
    if condition == "positivity":
        eps1, eps2, limit, j = (1.0 + rel) * eps1_star, 0.5 * max(eps2_star, 0.0), eps1_star, int(
            np.abs(Gi).sum(axis=0).argmax())
    else:
        eps1, eps2, limit = 0.5 * eps1_star, (1.0 + rel) * eps2_star, eps2_star
        j = int(np.abs(G @ M @ Gi).sum(axis=0).argmax())
    w = Gi[:, j]
    witness = w * box / np.abs(w).max()
    act = {"kind": "leaky_relu", "negative_slope": 0.0}
    doc = {
        "format": "lyapcert/v1",
        "system": {"kind": "platoon", "vehicles": N, "dt": DT},
        "lyapunov": {"kind": "separable", "activation": act, "layers": _l1_layers(T),
                     "weights": c.tolist(),
                     "supply": {"activation": act, "layers": _l1_layers(min(supply * s, 1e11) * T)}},
        "controller": {"activation": act, "layers": [{"weight": [list(K)], "bias": None}],
                       "output_bounds": {"lower": [-100.0], "upper": [100.0]}},
        "region": {"lower": [-box] * (2 * N), "upper": [box] * (2 * N)},
        "eps1": float(eps1), "eps2": float(eps2),
    }
    name = f"N{N}-a{anisotropy:g}-h{supply:g}-{condition}-{rel:+g}"
    return LimitCase(name, doc, condition, rel <= 0.0, witness, G, M, float(eps1 if condition == "positivity"
                                                                              else eps2), limit)


def violation(case: LimitCase, x: np.ndarray) -> float:
    """The claim's violation at x, from G and M alone (independent of the verifier's evaluations)."""
    V = float(np.abs(case.G @ x).sum())
    if case.condition == "positivity":
        return case.doc["eps1"] * float(np.abs(x).sum()) - V
    return float(np.abs(case.G @ (case.M @ x)).sum()) - (1.0 - case.doc["eps2"]) * V


def family(Ns=(1, 2, 6, 100), anisotropies=(1.0, 1e-3, 1e-6, 1e-10), supplies=(1.0, 1e6, 1e11),
           rels=(-0.03, -0.005, 0.005, 0.03)) -> list[LimitCase]:
    return [limit_case(N, a, h, cond, rel) for N in Ns for a in anisotropies if representable(N, a)
            for h in supplies for cond in ("positivity", "decrease") for rel in rels]


def decay(anisotropy: float) -> float:
    """The q ``limit_case`` uses for this anisotropy."""
    T = np.diag([1.0, anisotropy]) @ modal()
    Ti = np.linalg.inv(T)
    rho, s = induced_l1(T @ closed_loop(1) @ Ti), induced_l1(T @ closed_loop(2)[2:, :2] @ Ti)
    return min(0.9, 0.5 * (1.0 - rho) / s)


def representable(N: int, anisotropy: float) -> bool:
    """Whether ``c_N = q^(N-1)`` stays a normal float64 far from underflow (q shrinks with the anisotropy)."""
    return bool(decay(anisotropy) ** (N - 1) > 1e-290)
