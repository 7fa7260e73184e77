"""The joint-polytope robust claim (verifier.claims.robust_polytope) against closed forms (issue 30).

For a linear law ``u = k z`` (clamp never active) the closed loop of the whole platoon is ``x' = M x + E a_0``
(``M``: ``F = A - B k`` on the diagonal blocks, ``B k`` below them; ``E = (0, dt, 0, ...)``).  P is built here,
independently of the code under test, as a lambda-contractive set of M: the intersection of ``|e_k (M / lambda)^t
x| <= 1`` until the next step adds nothing (checked by scipy's linprog), redundant rows dropped.  Then
``max_P c_j M x <= lambda b_j`` for every facet and P is robustly invariant exactly for

    a_max <= a* = min_j (b_j - max_(x in P) c_j M x) / |c_j E|

(every maximum by scipy's linprog, not by the verifier).  Scaling P by r at fixed a_max: invariant exactly for
``r >= a_max / a*``.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.optimize import linprog
from scipy.spatial import HalfspaceIntersection

from tests.verifier.factories import linear_platoon_doc
from verifier.claims.robust_polytope import PolytopeCheck
from verifier.claims.robust_polytope_proof import _weights, groups, polytope_results
from verifier.claims.robust_set import ROBUST_SET_IN_BOX, ROBUST_SET_INVARIANCE, RobustSetCheck
from verifier.claims.robust_set_proof import robust_set_results
from verifier.cli import main as cli
from verifier.model.certificate import Certificate
from verifier.model.certificate_io import CertificateError, parse_certificate
from verifier.options import VerifyOptions
from verifier.results import Status
from verifier.verify import verify_certificate

DT = 0.1
OPTIONS = VerifyOptions.of(workers=1, attack_time_s=0.0)
CHECKPOINTS = Path(__file__).resolve().parents[2] / "checkpoints"
GAINS = {"slow": np.array([1.2, 8.0]), "fast": np.array([4.0, 6.0])}


def _loop(n: int, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(M (2n, 2n), E (2n,))`` of the module doc."""
    A, B = np.array([[1.0, DT], [0.0, 1.0]]), np.array([0.0, DT])
    M = np.zeros((2 * n, 2 * n))
    for i in range(n):
        M[2 * i: 2 * i + 2, 2 * i: 2 * i + 2] = A - np.outer(B, k)
        if i:
            M[2 * i: 2 * i + 2, 2 * i - 2: 2 * i] = np.outer(B, k)
    E = np.zeros(2 * n)
    E[1] = DT
    return M, E


def _lp_max(c: np.ndarray, C: np.ndarray, b: np.ndarray) -> float:
    res = linprog(-c, A_ub=C, b_ub=b, bounds=(None, None), method="highs")
    assert res.status == 0
    return float(-res.fun)


def _contractive(n: int, k: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """P of the module doc: ``(C, b)``."""
    M, _ = _loop(n, k)
    rows: list[np.ndarray] = []
    Mt = np.eye(2 * n)
    for t in range(200):
        R = np.vstack([Mt, -Mt])
        if t and all(_lp_max(c, np.array(rows), np.ones(len(rows))) <= 1.0 + 1e-9 for c in R):
            break
        rows += list(R)
        Mt = Mt @ (M / lam)
    C, b = np.array(rows), np.ones(len(rows))
    keep = np.ones(len(b), dtype=bool)
    for j in range(len(b)):
        keep[j] = False
        keep[j] = _lp_max(C[j], C[keep], b[keep]) > b[j] * (1.0 - 1e-9)
    return C[keep], b[keep]


def _a_star(C: np.ndarray, b: np.ndarray, n: int, k: np.ndarray) -> float:
    M, E = _loop(n, k)
    top = np.array([_lp_max(c @ M, C, b) for c in C])
    cE = np.abs(C @ E)
    assert np.all(top < b)
    return float(np.min((b - top)[cE > 0] / cE[cE > 0]))


def _doc(C: np.ndarray, b: np.ndarray, n: int, k: np.ndarray, a_max: float, box: float | list[float] = 3.0,
         clamp: float = 1000.0, **system: float) -> dict:
    half = [box] * (2 * n) if np.isscalar(box) else list(box)
    return linear_platoon_doc(n, k, DT, a_max, half, {"kind": "polytope", "facets": C.tolist(), "offsets": b.tolist()},
                              clamp, **system)


def _results(doc: dict) -> dict:
    return polytope_results(PolytopeCheck.from_certificate(Certificate.model_validate(doc)), OPTIONS, None)


def _by_hand(doc: dict, result, clamp: float = 1000.0) -> None:
    """The counterexample re-checked in numpy: x in P, |a_0| <= a_max, f(x, a_0) outside P."""
    C, b = np.asarray(doc["robust_set"]["facets"]), np.asarray(doc["robust_set"]["offsets"])
    k = np.asarray(doc["controller"]["layers"][0]["weight"][0])
    x, a0 = np.asarray(result.counterexample), result.disturbance[0]
    assert abs(a0) <= doc["system"]["leader_accel_max"]
    assert np.all(C @ x <= b)
    Z = x.reshape(-1, 2)
    u = np.clip(Z @ k, -clamp, clamp)
    prev = np.concatenate([[a0], u[:-1]])
    nxt = np.stack([Z[:, 0] + DT * Z[:, 1], Z[:, 1] + DT * (prev - u)], axis=1).reshape(-1)
    assert float((C @ nxt - b).max()) > 0.0


@pytest.fixture(scope="module")
def sets() -> dict:
    out = {(n, g): _contractive(n, GAINS[g], 0.97 if g == "fast" else 0.99) for n in (1, 2) for g in GAINS}
    return out | {(3, "fast"): _contractive(3, GAINS["fast"], 0.97)}


@pytest.mark.parametrize("n, gains", [(1, "slow"), (2, "slow"), (2, "fast"), (3, "fast")])
@pytest.mark.parametrize("factor", [0.97, 0.99, 1.01, 1.03])
def test_closed_form_leader_bound(sets, n: int, gains: str, factor: float) -> None:
    C, b = sets[n, gains]
    k = GAINS[gains]
    doc = _doc(C, b, n, k, factor * _a_star(C, b, n, k))
    r = _results(doc)
    assert r[ROBUST_SET_IN_BOX].status is Status.VERIFIED
    if factor < 1.0:
        assert r[ROBUST_SET_INVARIANCE].status is Status.VERIFIED, r[ROBUST_SET_INVARIANCE].message
        assert -1e-2 < r[ROBUST_SET_INVARIANCE].upper_bound <= 0.0
    else:
        assert r[ROBUST_SET_INVARIANCE].status is Status.VIOLATED, r[ROBUST_SET_INVARIANCE].message
        _by_hand(doc, r[ROBUST_SET_INVARIANCE])


@pytest.mark.parametrize("factor", [0.97, 1.03])
def test_scaling_p_at_fixed_leader_bound(sets, factor: float) -> None:
    """P scaled by r keeps itself at a_max exactly for r >= a_max / a*(P)."""
    C, b = sets[2, "fast"]
    k = GAINS["fast"]
    a_max = 1.0
    r_star = a_max / _a_star(C, b, 2, k)
    doc = _doc(C, factor * r_star * b, 2, k, a_max, box=10.0)
    r = _results(doc)
    if factor > 1.0:
        assert r[ROBUST_SET_INVARIANCE].status is Status.VERIFIED, r[ROBUST_SET_INVARIANCE].message
    else:
        assert r[ROBUST_SET_INVARIANCE].status is Status.VIOLATED, r[ROBUST_SET_INVARIANCE].message
        _by_hand(doc, r[ROBUST_SET_INVARIANCE])


@pytest.mark.parametrize("factor", [0.97, 1.03])
def test_a_product_set_as_block_rows_decides_as_the_product_set(factor: float) -> None:
    """The product-set test's polygons (vehicle 2 at factor r*), written as a joint polytope of block rows
    ``[C, 0] x <= b_1``, ``[0, C] x <= b_2``: the same verdicts and near-identical margins."""
    from tests.verifier.test_robust_set import K, _certificate, _facets, _template, _thresholds

    C2 = _facets()
    b1 = 1.05 * _template(C2)
    a_star, r_star, _ = _thresholds(C2, b1)
    product = _certificate([b1, factor * r_star * b1], C2, 0.9 * a_star)
    zero = np.zeros_like(C2)
    doc = json.loads(product.model_dump_json(exclude_none=True))
    blocks = np.vstack([np.hstack([C2, zero]), np.hstack([zero, C2])])
    doc["robust_set"] = {"kind": "polytope", "facets": blocks.tolist(),
                         "offsets": np.concatenate([b1, factor * r_star * b1]).tolist()}
    ours = _results(doc)
    theirs = robust_set_results(RobustSetCheck.from_certificate(product), OPTIONS, None)
    for c in (ROBUST_SET_INVARIANCE, ROBUST_SET_IN_BOX):
        assert ours[c].status is theirs[c].status, (ours[c].message, theirs[c].message)
    if factor > 1.0:
        assert ours[ROBUST_SET_INVARIANCE].upper_bound == pytest.approx(theirs[ROBUST_SET_INVARIANCE].upper_bound,
                                                                        abs=1e-5)
    else:
        _by_hand(doc, ours[ROBUST_SET_INVARIANCE])
    assert np.allclose(K, doc["controller"]["layers"][0]["weight"][0])


def _grid_a_star(C: np.ndarray, b: np.ndarray, k: np.ndarray, clamp: float, points: int = 801
                 ) -> tuple[float, np.ndarray]:
    """N = 1: ``min_j (b_j - max c_j f(x, 0)) / |c_j E|`` over a dense grid of P and dense points of its edges
    (scipy's vertices): every point a real point, so an upper bound on the true threshold, close to it.  Also
    returns the grid's ``max c_j f(x, 0)`` (m,), a lower bound on the true maxima."""
    lo = np.array([-_lp_max(-e, C, b) for e in np.eye(2)])
    hi = np.array([_lp_max(e, C, b) for e in np.eye(2)])
    g = np.stack(np.meshgrid(*[np.linspace(lo[i], hi[i], points) for i in range(2)]), axis=-1).reshape(-1, 2)
    g = g[np.all(g @ C.T <= b, axis=1)]
    V = HalfspaceIntersection(np.hstack([C, -b[:, None]]), np.zeros(2)).intersections
    V = V[np.argsort(np.arctan2(V[:, 1], V[:, 0]))]
    t = np.linspace(0.0, 1.0, 2001)[:, None, None]
    g = np.vstack([g, (V[None] * (1.0 - t) + np.roll(V, -1, axis=0)[None] * t).reshape(-1, 2)])
    u = np.clip(g @ k, -clamp, clamp)
    nxt = np.stack([g[:, 0] + DT * g[:, 1], g[:, 1] - DT * u], axis=1)
    top = (nxt @ C.T).max(axis=0)
    cE = np.abs(C[:, 1] * DT)
    return float(np.min((b - top)[cE > 0] / cE[cE > 0])), top


@pytest.mark.parametrize("factor", [0.97, 1.03])
def test_clamped_controller_against_a_dense_grid(sets, factor: float) -> None:
    """k = (4, 6) clamped at 80 % of its largest |k x| on P (the clamp acts inside P, the MILP has binaries):
    violated above the grid's threshold (a grid point is a real counterexample), verified below it."""
    C, b = sets[1, "fast"]
    k = GAINS["fast"]
    V = np.array([linprog(-np.sign(s) * k, A_ub=C, b_ub=b, bounds=(None, None), method="highs").x for s in (1, -1)])
    clamp = 0.8 * float(np.abs(V @ k).max())
    a_grid, top = _grid_a_star(C, b, k, clamp)
    assert 0.0 < a_grid < 0.5 * _a_star(C, b, 1, k)  # the clamp matters
    doc = _doc(C, b, 1, k, factor * a_grid, clamp=clamp)
    r = _results(doc)[ROBUST_SET_INVARIANCE]
    if factor < 1.0:
        assert r.status is Status.VERIFIED, r.message
        # the proven margin is no smaller than the grid's (real points), and the proof is not loose
        grid = float(np.max(top + np.abs(C[:, 1] * DT) * factor * a_grid - b))
        assert grid <= r.upper_bound < grid + 0.02 * float(b.min())
    else:
        assert r.status is Status.VIOLATED, r.message
        _by_hand(doc, r, clamp)


def test_in_box_both_verdicts_and_the_guarantee(sets) -> None:
    C, b = sets[2, "slow"]
    k = GAINS["slow"]
    n = 2
    hi = np.array([_lp_max(e, C, b) for e in np.eye(2 * n)])
    lo = np.array([-_lp_max(-e, C, b) for e in np.eye(2 * n)])
    half = 1.5 * np.maximum(hi, -lo)
    half[2] = 0.99 * hi[2]  # vehicle 2's spacing error leaves the box
    doc = _doc(C, b, n, k, 0.5 * _a_star(C, b, n, k), box=list(half))
    r = _results(doc)[ROBUST_SET_IN_BOX]
    assert r.status is Status.VIOLATED, r.message
    x = np.asarray(r.counterexample)
    assert np.all(C @ x <= b) and x[2] > half[2]
    half[2] = 1.01 * hi[2]
    doc = _doc(C, b, n, k, 0.5 * _a_star(C, b, n, k), box=list(half), headway=5.0)
    assert _results(doc)[ROBUST_SET_IN_BOX].status is Status.VERIFIED
    report = verify_certificate(Certificate.model_validate(doc), OPTIONS)
    g = report.guarantee.robust_set
    assert g is not None and g.kind == "polytope" and g.proven and g.facets == C.shape[0]
    assert np.allclose(g.spacing_min_m, lo[0::2], rtol=1e-8) and np.all(np.asarray(g.spacing_min_m) <= lo[0::2])
    assert np.allclose(g.speed_error_max_mps, hi[1::2], rtol=1e-8)
    assert np.all(np.asarray(g.speed_error_max_mps) >= hi[1::2])
    # s*: the largest s with s * box inside P, by hand at the box's 16 corners
    corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * (2 * n))).reshape(2 * n, -1).T * half
    s_star = float(np.min(b / (corners @ C.T).max(axis=0)))
    assert g.start_scale == pytest.approx(s_star, rel=1e-12) and g.start_scale <= s_star
    assert g.min_gap_m == pytest.approx(5.0 + lo[0::2].min(), rel=1e-8) and g.min_gap_m <= 5.0 + lo[0::2].min()
    assert any("joint polytope" in a for a in report.guarantee.assumptions)


def _base(sets) -> dict:
    C, b = sets[1, "slow"]
    return _doc(C, b, 1, GAINS["slow"], 0.1)


BAD = [
    (lambda d: d["robust_set"]["offsets"].__setitem__(0, -1.0), "every offset must be > 0"),
    (lambda d: d["robust_set"].update(facets=[[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]], offsets=[1.0] * 3), "unbounded"),
    (lambda d: d["robust_set"].update(facets=[r + [0.0, 0.0] for r in d["robust_set"]["facets"]]), "unbounded"),
    (lambda d: d["robust_set"].update(facets=np.vstack([np.eye(4), -np.eye(4)]).tolist(), offsets=[1.0] * 8),
     "expected 2 entries per row"),
    (lambda d: d["robust_set"]["facets"][1].append(0.0), "expected 2 entries (as facets[0])"),
    (lambda d: d["robust_set"]["offsets"].pop(), "one per facet"),
    (lambda d: d["robust_set"].update(facets=[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]], offsets=[1.0] * 3),
     "expected 2N entries"),
    (lambda d: d["robust_set"].update(facets=[[1.0, 0.0], [-1.0, 0.0]], offsets=[1.0] * 2), "at least 3"),
    (lambda d: d["robust_set"]["facets"].__setitem__(0, [0.0, 0.0]), "zero row"),
    (lambda d: d.update(claim={"kind": "sublevel", "rho": 1.0}), "needs the box claim"),
    (lambda d: d["system"].update(velocity_disturbance_max=0.01), "not velocity_disturbance_max"),
    (lambda d: d["robust_set"].update(facets=[[1.0] + [0.0] * 21] * 23, offsets=[1.0] * 23), "more than"),
    (lambda d: d["robust_set"]["offsets"].__setitem__(0, float("nan")), "offsets"),
]


@pytest.mark.parametrize("edit, needle", BAD)
def test_bad_joint_polytopes_name_the_field(sets, edit, needle: str) -> None:
    doc = _base(sets)
    edit(doc)
    with pytest.raises(ValidationError, match=re.escape(needle)):
        Certificate.model_validate(doc)


def test_cli_refuses_in_one_line_and_prints_the_robust_set(sets, tmp_path, capsys) -> None:
    doc = _base(sets)
    good = tmp_path / "good.json"
    good.write_text(json.dumps(doc))
    code = cli.main(["verify", str(good), "--quiet"])
    out = capsys.readouterr().out
    assert "robust set (proven; joint polytope" in out, out
    assert code in (0, 1, 3)
    bad = tmp_path / "bad.json"
    doc["robust_set"]["offsets"][0] = 0.0
    bad.write_text(json.dumps(doc))
    assert cli.main(["verify", str(bad), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "every offset must be > 0" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert cli.main(["verify", str(good), "--json"]) == code
    rs = json.loads(capsys.readouterr().out)["guarantee"]["robust_set"]
    assert rs["kind"] == "polytope" and rs["proven"] is True
    bad.unlink()
    cli.main(["check", str(tmp_path)])
    assert "(joint polytope; robust_set_invariance verified, in box verified, P's s*" in capsys.readouterr().out


@pytest.mark.parametrize("factor", [0.97, 1.03])
def test_separable_certificate_at_the_closed_form_leader_bound(factor: float) -> None:
    """platoon_n100_ceiling_k07's first 2 vehicles (separable V, k = (0.7, 8.9), clamp inactive on its box), P the
    lambda-contractive polytope of its loop scaled into the box: the compositional verify decides
    robust_set_invariance as the closed form says, and a verified report's start set is P's."""
    base = json.loads((CHECKPOINTS / "platoon_n100_ceiling_k07.json").read_text())
    n = 2
    base["system"]["vehicles"] = n
    base["lyapunov"]["weights"] = base["lyapunov"]["weights"][:n]
    base["region"] = {key: v[: 2 * n] for key, v in base["region"].items()}
    k = np.asarray(base["controller"]["layers"][0]["weight"][0])
    C, b = _contractive(n, k, 0.996)
    shrink = 0.45 / max(_lp_max(e, C, b) for e in np.vstack([np.eye(2 * n), -np.eye(2 * n)]))
    base["system"]["leader_accel_max"] = factor * shrink * _a_star(C, b, n, k)
    base["robust_set"] = {"kind": "polytope", "facets": C.tolist(), "offsets": (shrink * b).tolist()}
    report = verify_certificate(Certificate.model_validate(base), OPTIONS)
    r = report.conditions[ROBUST_SET_INVARIANCE]
    assert report.strategy == "compositional"
    if factor < 1.0:
        assert r.status is Status.VERIFIED, r.message
        assert report.verified and report.guarantee.start_scale == report.guarantee.robust_set.start_scale > 0.0
    else:
        assert r.status is Status.VIOLATED, r.message
        _by_hand(base, r, 5.0)


def test_error_paths_name_robust_set_for_both_kinds(sets) -> None:
    """The union's tags are no field: ``robust_set: offsets[...]`` for the joint polytope and, as before, for the
    product set."""
    doc = _base(sets)
    doc["robust_set"]["offsets"][0] = -1.0
    with pytest.raises(CertificateError) as err:
        parse_certificate(doc)
    assert err.value.errors[0][0] == "robust_set" and err.value.errors[0][1].startswith("offsets[0] = -1")
    doc = json.loads((CHECKPOINTS / "robust_perf_n2.json").read_text())
    doc["robust_set"]["offsets"][0][0] = -1.0
    with pytest.raises(CertificateError) as err:
        parse_certificate(doc)
    assert err.value.errors[0][0] == "robust_set" and err.value.errors[0][1].startswith("offsets[0][0] = -1")


@pytest.mark.parametrize("n", [1, 2])
def test_exactly_at_the_threshold_is_no_counterexample(sets, n: int) -> None:
    """At a_max = a* a facet is tight at a vertex of P: its float64 violation there is round-off, never reported
    as violated (and the tolerance rule does not prove it either)."""
    C, b = sets[n, "slow"]
    k = GAINS["slow"]
    doc = _doc(C, b, n, k, _a_star(C, b, n, k))
    r = verify_certificate(Certificate.model_validate(doc), OPTIONS).conditions[ROBUST_SET_INVARIANCE]
    assert r.status is Status.UNKNOWN, r.message


def test_robust_perf_n2_as_block_rows_decides_as_its_product_set() -> None:
    """robust_perf_n2 (perf_n1's clamped network, 72 facets per vehicle) as a joint polytope of block rows: the
    network's MILPs give the product set's verdict, margin and s*; each facet's model holds only the copies it
    reads (vehicle 1's facets one, vehicle 2's two, none for a facet along e_p)."""
    from bench.robust_polytope_walls import block_rows

    doc = json.loads((CHECKPOINTS / "robust_perf_n2.json").read_text())
    joint = block_rows(doc)
    ours = verify_certificate(Certificate.model_validate(joint), OPTIONS)
    theirs = verify_certificate(Certificate.model_validate(doc), OPTIONS)
    for c in (ROBUST_SET_INVARIANCE, ROBUST_SET_IN_BOX):
        assert ours.conditions[c].status is theirs.conditions[c].status is Status.VERIFIED
    assert ours.conditions[ROBUST_SET_INVARIANCE].upper_bound == pytest.approx(
        theirs.conditions[ROBUST_SET_INVARIANCE].upper_bound, abs=1e-9)
    assert ours.guarantee.robust_set.start_scale == pytest.approx(theirs.guarantee.robust_set.start_scale, rel=1e-12)
    check = PolytopeCheck.from_certificate(Certificate.model_validate(joint))
    split = groups(_weights(check)[1])
    # facets along e_p (c_v = 0) read no command at all: one model without a copy
    assert sorted(split) == [(), (0,), (0, 1)] and sum(len(v) for v in split.values()) == 144
