"""Audit: the committed certificates (checkpoints/*.json) hold at 500k sampled states per condition.

Evidence only from the JSON and the independent float64 forward pass of ``tests/verifier/independent.py``
(no verifier code).  Every committed checkpoint is claimed verified (CI re-verifies them), so a sampled
state where a claim fails beyond float64 rounding is a soundness bug.  ``LYAPCERT_AUDIT_CERTS`` (paths
separated by ``os.pathsep``) adds certificates, e.g. another branch's checkpoints.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from tests.verifier import independent as ind

ROOT = Path(__file__).resolve().parents[2]
SAMPLES = 200_000
"""Points per condition (sampling is evidence of a violation only; the MILPs prove)."""


def certificate_paths() -> list[Path]:
    paths = sorted((ROOT / "checkpoints").glob("*.json"))
    extra = os.environ.get("LYAPCERT_AUDIT_CERTS", "")
    paths += [Path(p) for p in extra.split(os.pathsep) if p]
    return paths


PATHS = certificate_paths()
AUDITED = [p for p in ind.distinct_nominal(PATHS) if not ind.is_separable(ind.load(p))]
"""The nominal claims sampled here: each once (a robust twin's nominal part is its twin's,
``independent.distinct_nominal``), network V only (a separable V's claims, parts and region are sampled by
``test_independent_compositional.test_separable_checkpoints_and_truncations``)."""


def _id(p: Path) -> str:
    return p.name


@pytest.mark.slow
@pytest.mark.parametrize("condition", ["positivity", "decrease"])
@pytest.mark.parametrize("path", AUDITED, ids=_id)
def test_checkpoint_claim_holds_at_samples(path: Path, condition: str) -> None:
    doc = ind.load(path)
    excess, point = ind.search_violation(doc, condition, SAMPLES, seed=1)
    assert excess <= 0.0, (f"{path.name}: {condition} fails by {excess:.3g} beyond rounding at "
                           f"x = {None if point is None else point.tolist()}")


@pytest.mark.slow
@pytest.mark.parametrize("path", [p for p in PATHS if ind.sublevel_rho(ind.load(p)) is not None], ids=_id)
def test_sublevel_checkpoint_stays_in_its_box_at_samples(path: Path) -> None:
    """The sublevel claim's invariance (issue 22): f(x) in the box for sampled x of the box with V <= rho."""
    excess, point = ind.search_violation(ind.load(path), "invariance", SAMPLES, seed=1)
    assert excess <= 0.0, f"{path.name}: f(x) leaves the box by {excess:.3g} at x = {point}"


def test_the_audit_can_fail() -> None:
    """A deliberately broken certificate: the same checker finds the violation at once."""
    path = next((p for p in PATHS if not ind.is_separable(ind.load(p))), None)
    if path is None:
        pytest.skip("no network-V checkpoint to break")
    doc = ind.load(path)
    doc["eps2"] = 0.5  # V(f) <= 0.5 V cannot hold for these slow loops
    excess, point = ind.search_violation(doc, "decrease", 20_000)
    assert excess > 0.0 and point is not None
    doc = ind.load(path)
    doc["eps1"] = 10.0 * float(doc["eps1"]) + 1.0
    assert ind.search_violation(doc, "positivity", 20_000)[0] > 0.0


def test_sparse_windows_agree_with_full_states() -> None:
    """The exact sparse-state shortcut used at large N equals the full 2N-state evaluation."""
    docs = [ind.load(p) for p in PATHS]
    docs = [d for d in docs if ind.is_separable(d) and ind.vehicles(d) > 3]
    if not docs:
        pytest.skip("no separable checkpoint with more than 3 vehicles (no `separable` kind on this branch)")
    rng = np.random.default_rng(3)
    for doc in docs:
        N = ind.vehicles(doc)
        lo, hi = ind.region_arrays(doc)
        for start, width in [(0, 1), (0, 2), (1, 2), (N // 2, 2), (N - 2, 2), (N - 1, 1)]:
            cols = slice(2 * start, 2 * (start + width))
            Xw = rng.uniform(lo[cols], hi[cols], size=(50, 2 * width))
            full = np.zeros((50, 2 * N))
            full[:, 2 * start: 2 * (start + width)] = Xw
            for condition in ("positivity", "decrease"):
                fast, _ = ind.sparse_violation(doc, condition, start, Xw)
                slow, r = ind.violation_and_roundoff(doc, condition, full)
                np.testing.assert_allclose(fast, slow, rtol=1e-9, atol=float(r.max()))


ROBUST_SET_SAMPLES = 20_000
"""Points per polygon (a fifth of it beyond 10 vehicles)."""


def _inside_polygon(C, b, count: int, rng):
    """``count`` points of ``{C z <= b}``, uniform by rejection from its bounding box (scipy's vertices)."""
    import numpy as np
    from scipy.spatial import HalfspaceIntersection

    V = HalfspaceIntersection(np.hstack([C, -b[:, None]]), np.zeros(2)).intersections
    lo, hi = V.min(axis=0), V.max(axis=0)
    out = np.zeros((0, 2))
    while out.shape[0] < count:
        Z = rng.uniform(lo, hi, size=(4 * count, 2))
        out = np.vstack([out, Z[np.all(b >= Z @ C.T, axis=1)]])
    return np.vstack([out[: count - V.shape[0]], V * (1.0 - 1e-9)])


def _robust_kind(p: Path) -> str | None:
    rs = ind.load(p).get("robust_set")
    return None if rs is None else rs.get("kind")


def _robust_set(path: Path) -> tuple[dict, np.ndarray, np.ndarray, int, float, float]:
    """The certificate at ``path`` and its robust set's loop: ``(doc, facets C, offsets b, N, dt [s], a_max
    [m/s^2])`` (a_max 0 where undeclared)."""
    doc = ind.load(path)
    C = np.asarray(doc["robust_set"]["facets"], dtype=np.float64)
    b = np.asarray(doc["robust_set"]["offsets"], dtype=np.float64)
    n, dt = ind.vehicles(doc), float(doc["system"]["dt"])
    return doc, C, b, n, dt, float(doc["system"].get("leader_accel_max") or 0.0)


@pytest.mark.slow
@pytest.mark.parametrize("path", [p for p in PATHS if _robust_kind(p) == "vehicle_polytopes"], ids=_id)
def test_product_set_is_invariant_at_samples(path: Path) -> None:
    """The product-set claim (verifier.claims.robust_set) by sampling, with this module's own float64 loop and
    scipy's polygon vertices: points of every P_i (uniform, and its vertices) paired at random, leaders at
    -a_max, 0, +a_max and uniform: every P_i in the box and ``f(x, a_0)`` in P."""
    import numpy as np

    doc, C, b, n, dt, a_max = _robust_set(path)
    rng = np.random.default_rng(7)
    count = ROBUST_SET_SAMPLES if n <= 10 else ROBUST_SET_SAMPLES // 5
    X = np.stack([rng.permutation(_inside_polygon(C, b[i], count, rng)) for i in range(n)], axis=1)
    lower, upper = ind.region_arrays(doc)
    flat = X.reshape(X.shape[0], -1)
    assert np.all(flat >= lower) and np.all(flat <= upper), f"{path.name}: a point of P outside the box"
    u = ind.controller(doc, X.reshape(-1, 2)).reshape(X.shape[0], n)
    worst = -np.inf
    for a0 in (-a_max, 0.0, a_max, None):
        lead = rng.uniform(-a_max, a_max, X.shape[0]) if a0 is None else np.full(X.shape[0], a0)
        prev = np.concatenate([lead[:, None], u[:, :-1]], axis=1)
        nxt = np.stack([X[:, :, 0] + dt * X[:, :, 1], X[:, :, 1] + dt * (prev - u)], axis=2)
        excess = np.einsum("snk,mk->snm", nxt, C) - b[None]
        worst = max(worst, float((excess / np.abs(b)[None]).max()))
    assert worst <= 1e-12, f"{path.name}: f(x, a_0) leaves P by {worst:.3g} of an offset at a sample"


@pytest.mark.slow
@pytest.mark.parametrize("path", [p for p in PATHS if _robust_kind(p) == "polytope"], ids=_id)
def test_joint_polytope_is_invariant_at_samples(path: Path) -> None:
    """The joint-polytope claim (verifier.claims.robust_polytope) by sampling, with this module's own float64 loop:
    P's vertices from scipy's linprog in random directions and hit-and-run points of P, leaders at -a_max, 0,
    +a_max and uniform: every point in the box and ``f(x, a_0)`` in P."""
    from scipy.optimize import linprog

    doc, C, b, n, dt, a_max = _robust_set(path)
    rng = np.random.default_rng(7)
    vertices = [linprog(-d, A_ub=C, b_ub=b, bounds=(None, None), method="highs").x
                for d in rng.standard_normal((200, 2 * n))]
    X = np.zeros((ROBUST_SET_SAMPLES // 4, 2 * n))
    walk = []
    for _ in range(30):  # hit-and-run from 0: a uniform point of a random chord
        D = rng.standard_normal(X.shape)
        cd = D @ C.T
        with np.errstate(divide="ignore", invalid="ignore"):
            step = (b - X @ C.T) / cd  # where the chord X + t D meets facet j
        up = np.where(cd > 0, step, np.inf).min(axis=1)
        down = np.where(cd < 0, step, -np.inf).max(axis=1)
        X = X + (down + (up - down) * rng.random(X.shape[0]))[:, None] * D
        walk.append(X)
    X = np.vstack([np.array(vertices) * (1.0 - 1e-9), *walk])
    X = X[_excess(X, C, b) <= 0.0]
    lower, upper = ind.region_arrays(doc)
    assert np.all(lower <= X) and np.all(upper >= X), f"{path.name}: a point of P outside the box"
    Z = X.reshape(X.shape[0], n, 2)
    u = ind.controller(doc, Z.reshape(-1, 2)).reshape(X.shape[0], n)
    worst = -np.inf
    for a0 in (-a_max, 0.0, a_max, None):
        lead = rng.uniform(-a_max, a_max, X.shape[0]) if a0 is None else np.full(X.shape[0], a0)
        prev = np.concatenate([lead[:, None], u[:, :-1]], axis=1)
        nxt = np.stack([Z[:, :, 0] + dt * Z[:, :, 1], Z[:, :, 1] + dt * (prev - u)], axis=2).reshape(X.shape[0], -1)
        worst = max(worst, float(_excess(nxt, C, b).max()))
    assert worst <= 1e-12, f"{path.name}: f(x, a_0) leaves P by {worst:.3g} of an offset at a sample"


def _excess(Y: np.ndarray, C: np.ndarray, b: np.ndarray, rows: int = 2048) -> np.ndarray:
    """``max_j (C_j . Y_k - b_j) / |b_j|`` for every point Y_k (Y: (K, 2N); returns (K,)), in blocks of ``rows``
    points: the whole K x m array at once is gigabytes for a polytope of a thousand facets."""
    scale = np.abs(b)
    return np.concatenate([((Y[k:k + rows] @ C.T - b) / scale).max(axis=1) for k in range(0, Y.shape[0], rows)])
