"""An independent float64 evaluator of ``lyapcert/v1`` claims, for the audit tests (no verifier imports).

It reads the certificate JSON (a dict) and implements the README's semantics from scratch, so that the
evidence side of ``test_independent_*.py`` shares no code with what it checks:

* a network: weights ``[out][in]``, a missing or null bias is zero, leaky ReLU (``negative_slope``, 0 is
  ReLU) after every layer but the last; the controller's output is ``clamp(net(x), lower, upper)``;
* platoon: ``x_i(k+1) = A x_i + B (u_{i-1} - u_i)``, ``u_0 = 0``, ``A = [[1, dt], [0, 1]]``, ``B = [0, dt]``;
  linear: ``x(k+1) = A x + B pi(x)``;
* V: a network of R^n, or (``kind: separable``) ``V(x) = sum_i c_i W(x_i)``;
* positivity violation ``eps1 ||x||_1 - V(x)``, decrease violation ``V(f(x)) - (1 - eps2) V(x)`` (> 0:
  the claim fails at x);
* the separable theorem's three conditions (issue 13): pair ``g(y, z) - h(y) + q_i h(z)`` with
  ``g(y, z) = W(A z + B (pi(y) - pi(z))) - (1 - eps2) W(z)``, supply ``-h(z)``, positivity
  ``eps1 ||z||_1 - c_i W(z)``.

Points are arrays of shape (batch, n); every value is float64 of shape (batch,).
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np


def load(path: str | Path) -> dict:
    """The certificate document at ``path``."""
    return json.loads(Path(path).read_text())


NOMINAL_ONLY_SYSTEM = ("leader_accel_max", "headway", "min_gap")
"""System fields that leave the nominal claim (positivity, decrease, region) unchanged."""


def nominal_key(doc: dict) -> str:
    """The nominal claim of a certificate as text: everything but metadata, ``robust_set`` and the system's
    leader and safety fields.  Two certificates with the same key make the same nominal claim."""
    rest = {k: v for k, v in doc.items() if k not in ("metadata", "robust_set")}
    rest["system"] = {k: v for k, v in doc["system"].items() if k not in NOMINAL_ONLY_SYSTEM}
    return json.dumps(rest, sort_keys=True)


def distinct_nominal(paths: list[Path]) -> list[Path]:
    """``paths`` less any certificate whose nominal claim (``nominal_key``) an earlier one, or one without a
    leader bound, already makes: the robust twins of committed certificates are audited once, nominally."""
    keys = [nominal_key(load(p)) for p in paths]
    plain = {k for p, k in zip(paths, keys, strict=True) if not load(p)["system"].get("leader_accel_max")}
    out, seen = [], set()
    for p, k in zip(paths, keys, strict=True):
        if k in seen or (k in plain and load(p)["system"].get("leader_accel_max")):
            continue
        seen.add(k)
        out.append(p)
    return out


def forward(net: dict, X: np.ndarray) -> np.ndarray:
    """The network ``net`` (a certificate's network dict) at the rows of X: shape (batch, out)."""
    a = float(net.get("activation", {}).get("negative_slope", 0.0))
    H = np.asarray(X, dtype=np.float64)
    layers = net["layers"]
    for k, layer in enumerate(layers):
        Wm = np.asarray(layer["weight"], dtype=np.float64)
        H = H @ Wm.T
        if layer.get("bias") is not None:
            H = H + np.asarray(layer["bias"], dtype=np.float64)
        if k < len(layers) - 1:
            H = np.where(H >= 0.0, H, a * H)
    return H


def controller(doc: dict, X: np.ndarray) -> np.ndarray:
    """``clamp(pi(X))``: shape (batch, m)."""
    net = doc["controller"]
    U = forward(net, X)
    bounds = net.get("output_bounds")
    if bounds is not None:
        U = np.clip(U, np.asarray(bounds["lower"], dtype=np.float64), np.asarray(bounds["upper"], dtype=np.float64))
    return U


def is_separable(doc: dict) -> bool:
    return doc["lyapunov"].get("kind", "network") == "separable"


def vehicles(doc: dict) -> int:
    return int(doc["system"]["vehicles"])


def successor(doc: dict, X: np.ndarray) -> np.ndarray:
    """``f(X)``, the closed loop's next state: shape (batch, n)."""
    X = np.asarray(X, dtype=np.float64)
    system = doc["system"]
    if system["kind"] == "linear":
        A = np.asarray(system["A"], dtype=np.float64)
        B = np.asarray(system["B"], dtype=np.float64)
        return X @ A.T + controller(doc, X) @ B.T
    dt = float(system["dt"])
    N = vehicles(doc)
    Xi = X.reshape(X.shape[0], N, 2)
    u = controller(doc, Xi.reshape(-1, 2)).reshape(X.shape[0], N)
    u_pred = np.concatenate([np.zeros((X.shape[0], 1)), u[:, :-1]], axis=1)
    nxt = np.stack([Xi[..., 0] + dt * Xi[..., 1], Xi[..., 1] + dt * (u_pred - u)], axis=-1)
    return nxt.reshape(X.shape)


def lyapunov(doc: dict, X: np.ndarray) -> np.ndarray:
    """``V(X)``: shape (batch,)."""
    X = np.asarray(X, dtype=np.float64)
    lyap = doc["lyapunov"]
    if not is_separable(doc):
        return forward(lyap, X)[:, 0]
    c = np.asarray(lyap["weights"], dtype=np.float64)
    per = forward(lyap, X.reshape(-1, 2))[:, 0].reshape(X.shape[0], c.shape[0])
    return per @ c


def sublevel_rho(doc: dict) -> float | None:
    """The sublevel claim's rho (issue 22), None for the box claim."""
    claim = doc.get("claim")
    return None if not claim else float(claim["rho"])


def onto_level(doc: dict, X: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """For a sublevel claim: points above the level pulled along their ray to a random fraction (0.9 to 1)
    of it (V is positively homogeneous when bias-free; else they are kept as they are)."""
    rho = sublevel_rho(doc)
    if rho is None:
        return X
    V = lyapunov(doc, X)
    over = V - rho > 0.0
    X = X.copy()
    X[over] *= (rho / V[over])[:, None] * rng.uniform(0.9, 1.0, size=(int(over.sum()), 1))
    return X


def violation_and_roundoff(doc: dict, condition: str, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The claim's violation at X (> 0: fails there; V's units, the state's for invariance) and a generous
    float64 rounding bound for it (1e-12 times the magnitudes it subtracts, at least 1e-300): two arrays of
    shape (batch,).  Under a sublevel claim decrease and invariance (f(x) in the region) are claimed only
    where ``V(x) <= rho``: elsewhere the violation is -inf."""
    X = np.asarray(X, dtype=np.float64)
    V = lyapunov(doc, X)
    if condition == "positivity":
        bound = float(doc["eps1"]) * np.abs(X).sum(axis=1)
        return bound - V, 1e-12 * (np.abs(bound) + np.abs(V)) + 1e-300
    rho = sublevel_rho(doc)
    outside = np.zeros(X.shape[0], bool) if rho is None else V - rho > 0.0
    if condition == "invariance":
        lo, hi = region_arrays(doc)
        F = successor(doc, X)
        v = np.maximum(F - hi, lo - F).max(axis=1)
        return np.where(outside, -np.inf, v), 1e-12 * np.abs(F).max(axis=1) + 1e-300
    if condition != "decrease":
        raise ValueError(f"unknown condition {condition!r}")
    Vf = lyapunov(doc, successor(doc, X))
    v = Vf - (1.0 - float(doc["eps2"])) * V
    return np.where(outside, -np.inf, v), 1e-12 * (np.abs(Vf) + np.abs(V)) + 1e-300


def violation(doc: dict, condition: str, X: np.ndarray) -> np.ndarray:
    """The claim's violation at X (> 0: fails there), V's units: shape (batch,)."""
    return violation_and_roundoff(doc, condition, X)[0]


# ---- the separable theorem's conditions --------------------------------------------------------------

def vehicle_boxes(doc: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    lo = np.asarray(doc["region"]["lower"], dtype=np.float64)
    hi = np.asarray(doc["region"]["upper"], dtype=np.float64)
    return [(lo[2 * i: 2 * i + 2], hi[2 * i: 2 * i + 2]) for i in range(lo.shape[0] // 2)]


def _w(doc: dict, Z: np.ndarray) -> np.ndarray:
    return forward(doc["lyapunov"], Z)[:, 0]


def _h(doc: dict, Z: np.ndarray) -> np.ndarray:
    return forward(doc["lyapunov"]["supply"], Z)[:, 0]


def _pi(doc: dict, Z: np.ndarray) -> np.ndarray:
    return controller(doc, Z)[:, 0]


def pair_condition(doc: dict, i: int, Y: np.ndarray | None, Z: np.ndarray) -> np.ndarray:
    """Vehicle i's (1-based) pair value ``g(y, z) - h(y) + q_i h(z)`` (Y None: the leader): (batch,)."""
    c = np.asarray(doc["lyapunov"]["weights"], dtype=np.float64)
    q = c[i] / c[i - 1] if i < c.shape[0] else 0.0
    dt = float(doc["system"]["dt"])
    Z = np.asarray(Z, dtype=np.float64)
    uz = _pi(doc, Z)
    uy = np.zeros_like(uz) if Y is None else _pi(doc, Y)
    nxt = np.stack([Z[:, 0] + dt * Z[:, 1], Z[:, 1] + dt * (uy - uz)], axis=1)
    value = _w(doc, nxt) - (1.0 - float(doc["eps2"])) * _w(doc, Z) + q * _h(doc, Z)
    return value if Y is None else value - _h(doc, Y)


def supply_condition(doc: dict, Z: np.ndarray) -> np.ndarray:
    """``-h(z)`` (> 0: the supply is negative there)."""
    return -_h(doc, Z)


def positivity_condition(doc: dict, i: int, Z: np.ndarray) -> np.ndarray:
    """``eps1 ||z||_1 - c_i W(z)`` for vehicle i (1-based)."""
    c = float(doc["lyapunov"]["weights"][i - 1])
    return float(doc["eps1"]) * np.abs(Z).sum(axis=1) - c * _w(doc, Z)


# ---- sampling ----------------------------------------------------------------------------------------

def box_points(lo: np.ndarray, hi: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` points of the box [lo, hi]: its corners (up to 4096), the centre moved to each face, a
    point per face (each coordinate at a bound, the others uniform), uniform samples, and uniform samples
    pushed to within 1e-3 of the boundary (one random coordinate); shape (count', n) with count' >= count."""
    n = lo.shape[0]
    parts = []
    if n <= 12:
        bits = (np.arange(2 ** n)[:, None] >> np.arange(n)) & 1
        parts.append(np.where(bits == 1, hi, lo))
    else:
        parts.append(np.where(rng.integers(0, 2, size=(4096, n)) == 1, hi, lo))
    centre = np.clip(np.zeros(n), lo, hi)
    axis = np.repeat(centre[None, :], 2 * n, axis=0)  # the centre with one coordinate at a bound
    axis[np.arange(n), np.arange(n)] = lo
    axis[n + np.arange(n), np.arange(n)] = hi
    parts.append(axis)
    faces = rng.uniform(lo, hi, size=(2 * n, n))
    faces[np.arange(n), np.arange(n)] = lo
    faces[n + np.arange(n), np.arange(n)] = hi
    parts.append(faces)
    rest = max(count - sum(p.shape[0] for p in parts), 0)
    uniform = rng.uniform(lo, hi, size=(rest - rest // 4, n))
    near = rng.uniform(lo, hi, size=(rest // 4, n))
    j = rng.integers(0, n, size=near.shape[0])
    side = rng.integers(0, 2, size=near.shape[0]) == 1
    gap = rng.uniform(0.0, 1e-3, size=near.shape[0]) * (hi[j] - lo[j])
    near[np.arange(near.shape[0]), j] = np.where(side, hi[j] - gap, lo[j] + gap)
    parts += [uniform, near]
    return np.vstack(parts)


def platoon_points(doc: dict, count: int, rng: np.random.Generator) -> np.ndarray:
    """States of the region (batch, 2N) that probe every vehicle's weight: a quarter of ``count`` uniform
    and near the boundary (``box_points``), the rest *sparse*: one or two adjacent vehicles (i-1, i) at a
    point of their boxes (a corner a third of the time), all other vehicles at rest.  Sparse states are
    where a separable V with geometrically decaying ``c_i`` is smallest and a tail vehicle's claim shows."""
    lo = np.asarray(doc["region"]["lower"], dtype=np.float64)
    hi = np.asarray(doc["region"]["upper"], dtype=np.float64)
    n = lo.shape[0]
    N = n // 2
    dense = box_points(lo, hi, count // 4, rng)
    m = count - dense.shape[0]
    X = np.zeros((max(m, 0), n))
    veh = rng.integers(0, N, size=X.shape[0])
    both = rng.integers(0, 2, size=X.shape[0]) == 1
    corner = rng.integers(0, 3, size=X.shape[0]) == 0
    rows = np.arange(X.shape[0])
    for k in (0, 1):
        for shift in (0, 1):
            sel = both if shift else np.ones(X.shape[0], bool)
            v = veh - shift
            sel = sel & (v >= 0)
            cols = 2 * v[sel] + k
            r = rows[sel]
            u = rng.uniform(lo[cols], hi[cols])
            X[r, cols] = np.where(corner[sel], np.where(rng.integers(0, 2, size=r.shape[0]) == 1, hi[cols], lo[cols]),
                                  u)
    return np.vstack([dense, X])


# ---- separable V at large N: exact sparse states -------------------------------------------------------

def window_document(doc: dict, start: int, width: int) -> dict:
    """The separable certificate of vehicles ``start .. start + width`` (0-based; the last one only when it
    exists) with the others at rest.  For bias-free W and pi (``pi(0) = 0``, ``W(0) = 0``, checked by
    ``sparse_violation``) a state whose only moving vehicles are ``start .. start + width - 1`` has the
    same V, and the same V(f), as its window: the vehicle ahead of the window is at rest (its control is
    0, like the leader's) and only the vehicle just behind the window is moved by the window's control."""
    N = vehicles(doc)
    stop = min(start + width + 1, N)
    c = doc["lyapunov"]["weights"][start:stop]
    out = dict(doc)
    out["system"] = dict(doc["system"], vehicles=stop - start)
    out["lyapunov"] = dict(doc["lyapunov"], weights=c)
    out["region"] = {"lower": doc["region"]["lower"][2 * start: 2 * stop],
                     "upper": doc["region"]["upper"][2 * start: 2 * stop]}
    return out


def at_rest_is_fixed(doc: dict) -> bool:
    """``pi(0) = 0`` and ``W(0) = 0`` exactly (what makes ``window_document`` exact)."""
    zero = np.zeros((1, 2))
    return bool(controller(doc, zero)[0, 0] == 0.0 and _w(doc, zero)[0] == 0.0)


def sparse_violation(doc: dict, condition: str, start: int, Xw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The claim's violation (and ``roundoff``) of the full N-vehicle state that moves vehicles ``start ..
    start + w - 1`` (w = Xw.shape[1] // 2) as Xw and keeps the others at rest."""
    if not at_rest_is_fixed(doc):
        raise ValueError("sparse states need pi(0) = 0 and W(0) = 0")
    sub = window_document(doc, start, Xw.shape[1] // 2)
    pad = 2 * vehicles(sub) - Xw.shape[1]
    X = np.hstack([Xw, np.zeros((Xw.shape[0], pad))])
    return violation_and_roundoff(sub, condition, X)


# ---- the audit: search a claim for a violation -----------------------------------------------------------

FULL_STATE_LIMIT = 12  # vehicles up to which every sample is a full state
CHUNK = 50_000


def region_arrays(doc: dict) -> tuple[np.ndarray, np.ndarray]:
    return (np.asarray(doc["region"]["lower"], dtype=np.float64),
            np.asarray(doc["region"]["upper"], dtype=np.float64))


def _worst(v: np.ndarray, r: np.ndarray, X: np.ndarray, best: tuple[float, np.ndarray | None]
           ) -> tuple[float, np.ndarray | None]:
    k = int(np.argmax(v - r))
    if v[k] - r[k] > best[0]:
        return float(v[k] - r[k]), X[k]
    return best


def search_violation(doc: dict, condition: str, samples: int, seed: int = 0) -> tuple[float, np.ndarray | None]:
    """The largest ``violation - roundoff`` over ``samples`` seeded states of the region, and its state
    (shape (n,)); > 0 means the claim fails at that state beyond float64 rounding.

    Linear systems and platoons of up to ``FULL_STATE_LIMIT`` vehicles: full states (``platoon_points`` or
    ``box_points``).  Larger separable platoons: 2,000 full states, then sparse states of one or two
    adjacent moving vehicles evaluated exactly on their window (``sparse_violation``), the last vehicles
    (smallest c_i) and the first ones always among them."""
    rng = np.random.default_rng(seed)
    best: tuple[float, np.ndarray | None] = (-np.inf, None)
    lo, hi = region_arrays(doc)
    if doc["system"]["kind"] == "linear":
        X = box_points(lo, hi, samples, rng)
        for k in range(0, X.shape[0], CHUNK):
            v, r = violation_and_roundoff(doc, condition, X[k: k + CHUNK])
            best = _worst(v, r, X[k: k + CHUNK], best)
        return best
    N = vehicles(doc)
    if N <= FULL_STATE_LIMIT or not is_separable(doc):
        X = platoon_points(doc, samples, rng)
        if condition != "positivity":
            X = onto_level(doc, X, rng)
        for k in range(0, X.shape[0], CHUNK):
            v, r = violation_and_roundoff(doc, condition, X[k: k + CHUNK])
            best = _worst(v, r, X[k: k + CHUNK], best)
        return best
    X = platoon_points(doc, 2000, rng)
    v, r = violation_and_roundoff(doc, condition, X)
    best = _worst(v, r, X, best)
    starts = np.concatenate([[0, 1, N - 2, N - 1], rng.integers(0, N, size=60)])
    per = max(samples // starts.shape[0], 1)
    for s in starts:
        for width in (1, 2):
            if s + width > N:
                continue
            wlo, whi = lo[2 * s: 2 * (s + width)], hi[2 * s: 2 * (s + width)]
            Xw = box_points(wlo, whi, per // 2, rng)
            val, rr = sparse_violation(doc, condition, int(s), Xw)
            k = int(np.argmax(val - rr))
            if val[k] - rr[k] > best[0]:
                full = np.zeros(2 * N)
                full[2 * s: 2 * (s + width)] = Xw[k]
                best = (float(val[k] - rr[k]), full)
    return best


def proven_excess(doc: dict, condition: str, proven: object, samples: int, seed: int = 0) -> float:
    """The largest sampled violation of the claim a verified result says it *proved* (issue 15's
    ``ConditionResult.proven``: the certificate's eps lowered to ``proven.eps``, or the additive form
    ``violation <= proven.slack``), beyond float64 rounding; > 0: the proven claim is false."""
    eps = getattr(proven, "eps", None)
    if eps is not None:
        lowered = dict(doc, **{"eps1" if condition == "positivity" else "eps2": float(eps)})
        return search_violation(lowered, condition, samples, seed)[0]
    slack = float(getattr(proven, "slack", 0.0))
    return search_violation(doc, condition, samples, seed)[0] - slack


def scale_v(doc: dict, s: float) -> dict:
    """V's last layer and eps1 times s (the same claim in other units of V)."""
    out = copy.deepcopy(doc)
    last = out["lyapunov"]["layers"][-1]
    last["weight"] = (np.asarray(last["weight"]) * s).tolist()
    if last.get("bias") is not None:
        last["bias"] = (np.asarray(last["bias"]) * s).tolist()
    out["eps1"] = doc["eps1"] * s
    return out
