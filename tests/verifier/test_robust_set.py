"""The product-set robust claim (verifier.claims.robust_set) against closed forms (issue 30).

For a linear law ``u = K z`` (clamp inactive on P) the closed loop of vehicle i is ``z' = F z + B u_prev``,
``F = A - B K``, and every quantity of the claim is the maximum of a linear function over a polygon, attained at
its vertices.  The vertices here come from ``scipy.spatial.HalfspaceIntersection`` (not the verifier's polar
hull), so the thresholds are independent of the code under test:

* vehicle 1 keeps ``P_1 = {C z <= b}`` exactly for ``a_max <= a* = min_j (b_j - max_v c_j F v) / |c_j B|``;
* vehicle 2 with ``P_2 = r P_1`` keeps it exactly for ``r >= r* = max_j |c_j B| U_1 / (b_j - max_v c_j F v)``,
  ``U_1 = max_v |K v|`` over P_1's vertices.

The polygon is a template fixed point ``b = T(b)`` (``T(b)_j = max_(P(b)) c_j F z + |c_j B|``, iterated on the
vertices) scaled by 1.05, so it is strictly contractive and every verdict is decided far from the tolerance.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.spatial import HalfspaceIntersection

from tests.verifier.factories import linear_platoon_doc
from verifier.claims.robust_set import ROBUST_SET_IN_BOX, ROBUST_SET_INVARIANCE, RobustSetCheck
from verifier.claims.robust_set_proof import robust_set_results
from verifier.compiled.polygons import polygon_vertices
from verifier.model.certificate import Certificate
from verifier.options import VerifyOptions
from verifier.results import Status
from verifier.verify import verify_certificate

DT = 0.1
K = np.array([4.0, 6.0])
OPTIONS = VerifyOptions.of(workers=1, attack_time_s=0.0)
CHECKPOINTS = Path(__file__).resolve().parents[2] / "checkpoints"


def _F(k: np.ndarray = K) -> tuple[np.ndarray, np.ndarray]:
    A = np.array([[1.0, DT], [0.0, 1.0]])
    B = np.array([0.0, DT])
    return A - np.outer(B, k), B


def _facets(m: int = 12) -> np.ndarray:
    angles = np.linspace(0.0, 2.0 * np.pi, m, endpoint=False) + np.pi / m  # off the axes (docs/verifier.md)
    return np.stack([np.cos(angles), 3.0 * np.sin(angles)], axis=1)


def _output_facets(k: np.ndarray, terms: int = 8) -> np.ndarray:
    """``_facets(16)`` and ``+-K F^t`` (t < terms), normalised: the directions that make ``max |K z|`` over the
    template close to the loop's l1 gain (docs/verifier.md, "Designing P")."""
    F, _ = _F(k)
    rows, c = [], np.asarray(k, dtype=np.float64)
    for _ in range(terms):
        rows += [c / np.linalg.norm(c), -c / np.linalg.norm(c)]
        c = c @ F
    return np.vstack([_facets(16), np.array(rows)])


def _vertices(C: np.ndarray, b: np.ndarray) -> np.ndarray:
    """scipy's half-space intersection: rows ``[C, -b]`` mean ``C z - b <= 0``."""
    return HalfspaceIntersection(np.hstack([C, -b[:, None]]), np.zeros(2)).intersections


def _template(C: np.ndarray, k: np.ndarray = K, steps: int = 20_000) -> np.ndarray:
    F, B = _F(k)
    b = np.abs(C @ B) + 1e-3
    for _ in range(steps):
        nb = (_vertices(C, b) @ F.T @ C.T).max(axis=0) + np.abs(C @ B)
        if np.all(np.abs(nb - b) <= 1e-13 * b.max()):
            break
        b = nb
    return nb


def _thresholds(C: np.ndarray, b: np.ndarray, k: np.ndarray = K) -> tuple[float, float, float]:
    """``(a*, r*, U_1)`` of the module doc."""
    F, B = _F(k)
    m = (_vertices(C, b) @ F.T @ C.T).max(axis=0)
    cB = np.abs(C @ B)
    U1 = float(np.abs(_vertices(C, b) @ k).max())
    return float(np.min((b - m) / cB)), float(np.max(cB * U1 / (b - m))), U1


def _certificate(offsets: list[np.ndarray], C: np.ndarray, a_max: float, k: np.ndarray = K,
                 box: float | None = None, **system: float) -> Certificate:
    """``box``: the half-width of every coordinate (None: twice the polygons' largest |coordinate|)."""
    n = len(offsets)
    if box is None:
        box = 2.0 * max(float(np.abs(_vertices(C, o)).max()) for o in offsets)
    doc = linear_platoon_doc(n, k, DT, a_max, [box] * (2 * n), {"kind": "vehicle_polytopes", "facets": C.tolist(),
                                                                 "offsets": [list(o) for o in offsets]}, **system)
    return Certificate.model_validate(doc)


@pytest.fixture(scope="module")
def polygon() -> tuple[np.ndarray, np.ndarray]:
    C = _facets()
    return C, 1.05 * _template(C)


def _by_hand(cert: Certificate, result, C: np.ndarray, k: np.ndarray = K) -> None:
    """The counterexample re-checked with the linear loop: x in P, f(x, a_0) outside P, |a_0| <= a_max."""
    x, a0 = np.asarray(result.counterexample), result.disturbance[0]
    assert abs(a0) <= cert.system.leader_accel_max
    b = np.asarray(cert.robust_set.offsets)
    Z = x.reshape(-1, 2)
    assert np.all(b >= Z @ C.T)
    F, B = _F(k)
    prev = np.concatenate([[a0], Z[:-1] @ k])
    nxt = Z @ F.T + np.outer(prev, B)
    assert float((nxt @ C.T - b).max()) > 0.0


def test_polygon_vertices_match_scipy(polygon) -> None:
    C, b = polygon
    ours = polygon_vertices(C, b)
    theirs = _vertices(C, b)
    for v in theirs:  # the same points (a facet through a vertex may repeat it: harmless for maxima)
        assert np.min(np.abs(ours - v).max(axis=1)) < 1e-12
    for v in ours:
        assert np.min(np.abs(theirs - v).max(axis=1)) < 1e-12


@pytest.mark.parametrize("factor", [0.97, 0.99, 1.01, 1.03])
def test_vehicle_1_at_the_closed_form_leader_bound(polygon, factor: float) -> None:
    C, b = polygon
    a_star = _thresholds(C, b)[0]
    cert = _certificate([b], C, factor * a_star)
    r = robust_set_results(RobustSetCheck.from_certificate(cert), OPTIONS, None)
    assert r[ROBUST_SET_IN_BOX].status is Status.VERIFIED
    if factor < 1.0:
        assert r[ROBUST_SET_INVARIANCE].status is Status.VERIFIED, r[ROBUST_SET_INVARIANCE].message
    else:
        assert r[ROBUST_SET_INVARIANCE].status is Status.VIOLATED, r[ROBUST_SET_INVARIANCE].message
        _by_hand(cert, r[ROBUST_SET_INVARIANCE], C)


@pytest.mark.parametrize("factor", [0.97, 0.99, 1.01, 1.03])
def test_vehicle_2_at_the_closed_form_scale(polygon, factor: float) -> None:
    C, b = polygon
    a_star, r_star, _ = _thresholds(C, b)
    cert = _certificate([b, factor * r_star * b], C, 0.9 * a_star)
    r = robust_set_results(RobustSetCheck.from_certificate(cert), OPTIONS, None)
    assert r[ROBUST_SET_IN_BOX].status is Status.VERIFIED
    if factor > 1.0:
        assert r[ROBUST_SET_INVARIANCE].status is Status.VERIFIED, r[ROBUST_SET_INVARIANCE].message
    else:
        assert r[ROBUST_SET_INVARIANCE].status is Status.VIOLATED, r[ROBUST_SET_INVARIANCE].message
        _by_hand(cert, r[ROBUST_SET_INVARIANCE], C)


def test_in_box_both_verdicts_and_the_guarantee(polygon) -> None:
    C, b = polygon
    a_star = _thresholds(C, b)[0]
    V = _vertices(C, b)
    top = float(np.abs(V).max())
    small = _certificate([b], C, 0.5 * a_star, box=0.99 * top)
    r = robust_set_results(RobustSetCheck.from_certificate(small), OPTIONS, None)
    assert r[ROBUST_SET_IN_BOX].status is Status.VIOLATED
    x = np.asarray(r[ROBUST_SET_IN_BOX].counterexample)
    assert np.all(x @ C.T <= b) and np.abs(x).max() > 0.99 * top
    cert = _certificate([b], C, 0.5 * a_star, box=2.0 * top, headway=5.0)
    report = verify_certificate(cert, OPTIONS)
    g = report.guarantee
    assert report.conditions[ROBUST_SET_INVARIANCE].status is Status.VERIFIED
    assert g.robust_set is not None and g.robust_set.proven
    lo = V[:, 0].min()
    assert g.robust_set.spacing_min_m[0] == pytest.approx(lo, rel=1e-8)
    # s*: the largest s with s * box inside P, by hand at the box's corners
    corners = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]]) * 2.0 * top
    s_star = float(np.min(b / (corners @ C.T).max(axis=0)))
    assert g.robust_set.start_scale == pytest.approx(s_star, rel=1e-12)
    assert g.robust_set.start_scale <= s_star
    assert g.robust_set.min_gap_m == pytest.approx(5.0 + lo, rel=1e-8) and g.robust_set.min_gap_m <= 5.0 + lo
    # this V (||x||_1) does not decrease for this loop: the report is not verified, so no start set, no gap
    assert not report.verified and g.start_scale is None and g.min_gap_m is None


@pytest.mark.parametrize("edit, needle", [
    (lambda d: d["robust_set"].update(offsets=[[-1.0] * 12]), "every offset must be > 0"),
    (lambda d: d["robust_set"].update(facets=[[1.0, 0.1], [1.0, -0.1], [0.9, 0.0]], offsets=[[1.0] * 3]),
     "unbounded"),
    (lambda d: d["robust_set"].update(offsets=[[1.0] * 12, [1.0] * 12]), "expected 1 rows"),
    (lambda d: d["robust_set"].update(offsets=[[1.0] * 11]), "expected 12 entries"),
    (lambda d: d.update(claim={"kind": "sublevel", "rho": 1.0}), "needs the box claim"),
    (lambda d: d["robust_set"].update(facets=[[0.0, 0.0]] + [[1.0, 1.0]] * 11), "zero row"),
])
def test_bad_robust_sets_name_the_field(polygon, edit, needle: str) -> None:
    C, b = polygon
    doc = json.loads(_certificate([b], C, 0.1).model_dump_json(exclude_none=True))
    edit(doc)
    with pytest.raises(ValidationError, match=needle):
        Certificate.model_validate(doc)


def test_a_tight_facet_is_not_a_counterexample() -> None:
    """A facet along e_p (c_v = 0) of a fixed point is tight by construction at its point with e_v = 0: the
    float64 violation there is round-off, never reported as violated."""
    C = np.vstack([_facets(), [[1.0, 0.0], [-1.0, 0.0]]])
    b = _template(C)
    cert = _certificate([b], C, 0.0)
    r = robust_set_results(RobustSetCheck.from_certificate(cert), OPTIONS, None)
    assert r[ROBUST_SET_INVARIANCE].status is not Status.VIOLATED


COMPOSITIONAL_N = 10
"""The first vehicles of platoon_n100_ceiling_k07 (a truncation's conditions are a subset of the original's)."""


@pytest.mark.slow
@pytest.mark.parametrize("factor", [0.99, 1.01])
def test_compositional_at_the_closed_form_leader_bound(factor: float) -> None:
    """platoon_n100_ceiling_k07's first 10 vehicles (separable V, k = (0.7, 8.9), clamp inactive on its box),
    its product set the template polygon of its loop, vehicle i's scaled by 1.01 max(r*, U) times vehicle
    i-1's (so every follower holds), vehicle 1 at factor * a*: the compositional verify decides
    robust_set_invariance as the closed form says."""
    base = json.loads((CHECKPOINTS / "platoon_n100_ceiling_k07.json").read_text())
    n = COMPOSITIONAL_N
    base["system"]["vehicles"] = n
    base["lyapunov"]["weights"] = base["lyapunov"]["weights"][:n]
    base["region"] = {key: v[: 2 * n] for key, v in base["region"].items()}
    k = np.asarray(base["controller"]["layers"][0]["weight"][0])
    C = _output_facets(k)
    unit = 1.02 * _template(C, k)
    a_star, r_star, U = _thresholds(C, unit, k)
    scales = [1.0]
    for _ in range(n - 1):
        scales.append(scales[-1] * 1.01 * max(r_star, U))
    top = float(np.abs(_vertices(C, unit)).max())
    shrink = 0.45 / (top * scales[-1])  # the last polygon inside the box 0.5
    base["system"]["leader_accel_max"] = factor * a_star * shrink
    base["robust_set"] = {"kind": "vehicle_polytopes", "facets": C.tolist(),
                          "offsets": [list(s * shrink * unit) for s in scales]}
    cert = Certificate.model_validate(base)
    if factor < 1.0:  # the whole compositional verify: the nominal proof and the product set, the guarantee
        report = verify_certificate(cert, OPTIONS)
        assert report.strategy == "compositional"
        results = report.conditions
        assert results[ROBUST_SET_INVARIANCE].status is Status.VERIFIED, results[ROBUST_SET_INVARIANCE].message
        assert report.verified and report.guarantee.start_scale == report.guarantee.robust_set.start_scale
    else:  # the product set's verdict alone (the nominal compositional proof, 10 s, is the 0.99 case's)
        results = robust_set_results(RobustSetCheck.from_certificate(cert), OPTIONS, None)
        assert results[ROBUST_SET_INVARIANCE].status is Status.VIOLATED, results[ROBUST_SET_INVARIANCE].message
        _by_hand(cert, results[ROBUST_SET_INVARIANCE], C, k)
    assert results[ROBUST_SET_IN_BOX].status is Status.VERIFIED


def test_nearly_repeated_half_planes_give_no_vertex_outside() -> None:
    """rsim30's polygon (vehicle 3 of a set built for start_n3's loop): facets 6 and 7's points ``c_j / b_j``
    agree to 2e-12, and the hull's 2 x 2 solve for them gave a vertex 1.27e-4 outside P.  Every vertex is now
    inside, and scipy's vertices are among them."""
    C = np.array([[-1.052963715477, -7.019758103179], [-0.923943821759, -6.159625478394],
                  [-0.810732766209, -5.404885108063], [-0.5, 0.0], [0.5, 0.0],
                  [0.810732766209, 5.404885108063], [0.923943821759, 6.159625478394],
                  [1.052963715477, 7.019758103179]])
    b = np.array([1.2987802631935121, 1.1396404095998485, 0.9999999999991195, 1.0, 1.0, 1.0000000000009188,
                  1.1396404096002481, 1.2987802631929122])
    V = polygon_vertices(C, b)
    assert np.all(V @ C.T - b <= 1e-12)
    for v in _vertices(C, b):
        assert np.min(np.abs(V - v).max(axis=1)) < 1e-9
