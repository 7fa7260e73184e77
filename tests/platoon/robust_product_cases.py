"""Robust product sets of linear platoon loops, invariant by construction (issue 30's test cases for
``bench/robust_product_sim.py``), built here independently of ``trainer.robust_set``.

Under ``u_i = K x_i`` (clamp inactive on P) vehicle i obeys ``x_i(k+1) = F x_i + B w_i``, ``F = A - B K``,
``w_1 = a_0`` with ``|a_0| <= a_max`` and ``w_i = K x_(i-1)`` with ``|w_i| <= W_i = max_{P_(i-1)} |K x|``.  P_i is the
maximal robust invariant set of that loop inside ``X_i = {box_i, |K x| <= kappa_i}`` (``product_set``)::

    O_0 = X_i,  O_(t+1) = O_t intersect {x : c F x <= b - |c B| W_i for every row (c, b) of O_t}

until every new row is redundant (an LP).  Each P_i is then robust invariant by construction; ``invariance_gap``
re-checks it by LPs.  The facets of all vehicles are pooled (``robust_set`` shares facets); a facet that is not
P_i's own gets P_i's support in its direction as the offset (redundant there).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from scipy.optimize import linprog


def loop_matrices(K: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(F (2, 2), B (2,))`` of one vehicle under ``u = K x``."""
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([0.0, dt])
    return A - np.outer(B, K), B


def support(C: np.ndarray, b: np.ndarray, d: np.ndarray) -> float:
    """``max d . x`` over ``{C x <= b}`` (an LP; inf where unbounded in direction d)."""
    res = linprog(-d, A_ub=C, b_ub=b, bounds=[(None, None)] * 2, method="highs")
    if res.status == 3:
        return np.inf
    if res.status != 0:
        raise RuntimeError(f"support LP: {res.message}")
    return -float(res.fun)


def max_rpi(F: np.ndarray, B: np.ndarray, W: float, C: np.ndarray, b: np.ndarray,
            rounds: int = 2000) -> tuple[np.ndarray, np.ndarray]:
    """The maximal robust invariant set inside ``{C x <= b}`` (module doc): its rows ``(C, b)``."""
    C, b = C.copy(), b.copy()
    frontier = list(range(len(C)))
    for _ in range(rounds):
        new = []
        for j in frontier:
            c, off = C[j] @ F, b[j] - abs(C[j] @ B) * W
            if off <= 0.0:
                raise ValueError("no robust invariant set inside the constraints")
            if support(C, b, c) > off * (1.0 + 1e-9):
                C, b = np.vstack([C, c]), np.append(b, off)
                new.append(len(C) - 1)
        if not new:
            return _prune(C, b)
        frontier = new
    raise RuntimeError("the maximal robust invariant set did not converge")


def _prune(C: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop redundant rows and normalise every row by its offset (``c x <= 1``)."""
    keep = []
    for j in range(len(C)):
        rest = keep + list(range(j + 1, len(C)))
        if support(C[rest], b[rest], C[j]) > b[j] * (1.0 + 1e-9):
            keep.append(j)
    return C[keep], b[keep]


def u_gain(K: np.ndarray, dt: float, steps: int = 20_000) -> float:
    """``sum_t |K F^t B|``: the l1 gain from a vehicle's disturbance w to its own input u = K x."""
    F, B = loop_matrices(K, dt)
    total, x = 0.0, B.copy()
    for _ in range(steps):
        total += abs(K @ x)
        x = F @ x
    return total


def product_set(K: tuple[float, float], dt: float, vehicles: int, a_max: float, half: np.ndarray,
                u_max: float = 5.0, room: float = 1.1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(facets (m, 2), offsets (N, m), W (N,))``: the pooled product set of the module doc; ``half`` (N, 2): the
    box's half-widths (e_p [m], e_v [m/s]) per vehicle.  Vehicle i's input is bounded by ``|K x| <= kappa_i =
    min(u_max, room W_i sum_t |K F^t B|)`` (room above the smallest invariant set's input range), so that the
    next vehicle's disturbance stays small (a maximal set would hand it the whole clamp range)."""
    K = np.asarray(K, dtype=np.float64)
    F, B = loop_matrices(K, dt)
    g_u = u_gain(K, dt)
    sets, W, w = [], [], a_max
    for i in range(vehicles):
        kappa = min(u_max, room * w * g_u)
        X_C = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0], K, -K])
        X_b = np.array([half[i, 0], half[i, 0], half[i, 1], half[i, 1], kappa, kappa])
        C, b = max_rpi(F, B, w, X_C, X_b)
        sets.append((C, b))
        W.append(w)
        w = max(support(C, b, K), support(C, b, -K))
    facets = np.unique(np.round(np.vstack([C / b[:, None] for C, b in sets]), 12), axis=0)
    offsets = np.array([[support(C, b, f) for f in facets] for C, b in sets])
    return facets, offsets, np.array(W)


def invariance_gap(K: tuple[float, float], dt: float, facets: np.ndarray, offsets: np.ndarray,
                   a_max: float) -> float:
    """``max_ij (max_{x in P_i, |w| <= W_i} c_j (F x + B w) - b_ij) / b_ij`` by LPs (<= 0: P robust invariant;
    ``W_1 = a_max``, ``W_i = max_{P_(i-1)} |K x|``)."""
    K = np.asarray(K, dtype=np.float64)
    F, B = loop_matrices(K, dt)
    worst, w = -np.inf, a_max
    for b in offsets:
        for c, off in zip(facets, b, strict=True):
            worst = max(worst, (support(facets, b, c @ F) + abs(c @ B) * w - off) / off)
        w = max(support(facets, b, K), support(facets, b, -K))
    return worst


def case(base: str | Path, a_max: float, scale: float = 1.0, room: float = 1.1) -> dict:
    """The certificate ``base`` (a platoon certificate whose controller is one linear layer ``K``) with
    ``system.leader_accel_max = a_max`` and the product set of ``product_set`` (every offset times ``scale``:
    ``scale < 1`` makes a set that is too small; ``room``: ``product_set``'s) as its ``robust_set``."""
    doc = json.loads(Path(base).read_text())
    layers = doc["controller"]["layers"]
    if len(layers) != 1 or layers[0].get("bias"):
        raise ValueError(f"{base}: the controller must be one linear layer u = K x")
    K = tuple(layers[0]["weight"][0])
    N, dt = doc["system"]["vehicles"], doc["system"]["dt"]
    lo, hi = np.asarray(doc["region"]["lower"]), np.asarray(doc["region"]["upper"])
    facets, offsets, _ = product_set(K, dt, N, a_max, np.minimum(-lo, hi).reshape(N, 2),
                                     float(doc["controller"]["output_bounds"]["upper"][0]), room)
    doc["system"]["leader_accel_max"] = a_max
    doc["robust_set"] = {"kind": "vehicle_polytopes", "facets": facets.tolist(), "offsets": (scale * offsets).tolist()}
    doc.setdefault("metadata", {})["robust_set"] = (
        f"tests/platoon/robust_product_cases.py {base} --a-max {a_max:g} --scale {scale:g} --room {room:g}: the "
        "maximal robust "
        "invariant sets of the linear loop (clamp inactive), invariance re-checked by LPs")
    return doc


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="a test certificate with a robust_set (module doc)")
    parser.add_argument("base")
    parser.add_argument("--a-max", type=float, default=1.0)
    parser.add_argument("--scale", type=float, default=1.0)
    parser.add_argument("--room", type=float, default=1.1)
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    Path(args.out).write_text(json.dumps(case(args.base, args.a_max, args.scale, args.room), indent=1))
