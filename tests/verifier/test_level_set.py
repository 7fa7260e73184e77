"""The level-set plan (``verifier.strategies.level_set``): relative decrease proofs for V whose values spread over many
decades, checked against closed forms (l1 Lyapunov functions, linear controllers), LPs and sampling."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linprog

import verifier.strategies.block_box as block_box_mod
import verifier.strategies.level_set as level_set_mod
from verifier.claims.proven import smallest_nonzero_bound
from verifier.compiled.linear import PAPER_GAINS
from verifier.compiled.problem import Problem
from verifier.compiled.scaling import normalised
from verifier.compiled.separable_problem import expand
from verifier.encoding.splitting import homogeneous_scale
from verifier.model.certificate import Certificate
from verifier.model.certificate_io import certificate_to_json, load_certificate
from verifier.model.known_cases import (
    induced_l1,
    platoon_case,
    platoon_closed_loop,
    platoon_lyapunov_transform,
    separable_case,
)
from verifier.options import VerifyOptions
from verifier.results import Status
from verifier.strategies.level_box import outer_box, outer_boxes
from verifier.strategies.level_set import power_of_two_below
from verifier.strategies.level_units import describe_spread, scale_groups
from verifier.verify import verify_certificate

from .test_scaling import SCALES, scale_v

COUPLING = 0.02  # vehicle i's block of V weighted 0.02^(i-1): V's values spread over 0.02^(N-1)
NO_ATTACK = dict(attack_time_s=0.0, time_limit_s=120)


def spread_case(vehicles: int, holds: bool) -> tuple[Certificate, np.ndarray, np.ndarray]:
    """``V = ||T x||_1`` with blocks weighted ``COUPLING^(i-1)``, ``u_i = k^T x_i``; eps2 2e-3 below (holds) or
    above ``1 - ||T M T^-1||_1``; eps1 half the positivity limit either way.  Returns (cert, T, M)."""
    case = platoon_case(vehicles, holds, coupling=COUPLING)
    cert = case.certificate.model_copy(update={"eps1": 0.5 * case.positivity_limit})
    return cert, platoon_lyapunov_transform(vehicles, 0.1, coupling=COUPLING), platoon_closed_loop(vehicles, 0.1)


def twin_transform(vehicles: int) -> tuple[Certificate, np.ndarray]:
    """The separable N-vehicle twin expanded (monolithic V) and its T: ``V = ||T x||_1``, T = diag(c_i P)."""
    case = separable_case(vehicles, "holds")
    P = np.asarray(case.certificate.lyapunov.layers[0].weight)[: 2]  # the hidden layer is [P; -P]
    T = np.kron(np.diag(case.certificate.lyapunov.weights), P)
    return expand(case.certificate), T


def lp_extent(T: np.ndarray, level: float, lower: np.ndarray, upper: np.ndarray, j: int, sign: float) -> float:
    """``max sign * x_j`` subject to ``||T x||_1 <= level``, x in the box: an LP (scipy/HiGHS), variables (x, w)."""
    k, n = T.shape
    c = np.concatenate([-sign * np.eye(n)[j], np.zeros(k)])
    A = np.block([[T, -np.eye(k)], [-T, -np.eye(k)], [np.zeros((1, n)), np.ones((1, k))]])
    b = np.concatenate([np.zeros(2 * k), [level]])
    bounds = [(lo, hi) for lo, hi in zip(lower, upper, strict=True)] + [(0, None)] * k
    res = linprog(c, A_ub=A, b_ub=b, bounds=bounds, method="highs")
    assert res.status == 0
    return -res.fun


def _box_inputs(cert: Certificate) -> tuple[Problem, Problem, float, float]:
    """(problem, its normalised form, a level in normalised units, the same level in V's units): the level
    is a power of two below eps1 r, so below min V on the faces (positivity holds with eps1)."""
    problem = Problem.from_certificate(cert)
    units, pn = normalised(problem)
    level = power_of_two_below(pn.eps1 * smallest_nonzero_bound(pn))
    return problem, pn, level, level * units.v_scale


@pytest.mark.parametrize("name", ["twin-N4", "spread-N3", "spread-N5"])
def test_outer_box_contains_the_sublevel_set_and_is_tight(name):
    """Every sampled point of ``{V <= level}`` in H lies in the box, and so in the sampled box raced beside it;
    each bound of the tightened box is within [1, 1.002] times the exact extent from an LP in the
    certificate's units (``level_box.TIGHT_MARGIN`` 1e-3 over HiGHS's dual bound), the sampled box's within
    [1, 16] (the safety factor, and its growth)."""
    if name == "twin-N4":
        cert, T = twin_transform(4)
    else:
        cert, T, _ = spread_case(int(name[-1]), True)
    problem, pn, level, level_v = _box_inputs(cert)
    boxes, _ = outer_boxes(pn, pn.lower, pn.upper, level, VerifyOptions())
    first = outer_box(pn, pn.lower, pn.upper, level, VerifyOptions())
    assert np.array_equal(first[0], boxes[0][0]) and np.array_equal(first[1], boxes[0][1])
    x_scale = problem.upper[0] / pn.upper[0]
    boxes = [(b[0] * x_scale, b[1] * x_scale) for b in boxes]  # back to the certificate's units (exact)
    lo, hi = boxes[0]
    if len(boxes) == 2:  # the tightened box lies in the sampled one
        assert np.all(boxes[1][0] <= lo) and np.all(hi <= boxes[1][1])
    assert np.all(lo >= problem.lower) and np.all(hi <= problem.upper)
    n = problem.state_dim
    # sampling: uniform directions, one-vehicle directions and log-uniform block weights, then t in (0, 1]
    rng = np.random.default_rng(123)
    d = [rng.uniform(problem.lower, problem.upper, size=(2000, n))]
    for g in scale_groups(problem):
        one = np.zeros((500, n))
        one[:, g] = rng.uniform(problem.lower[g], problem.upper[g], size=(500, len(g)))
        d.append(one)
    w = np.repeat(10.0 ** rng.uniform(-8, 0, size=(2000, n // 2)), 2, axis=1)
    d.append(rng.uniform(problem.lower, problem.upper, size=(2000, n)) * w)
    D = np.vstack(d)
    v = np.abs(D @ T.T).sum(axis=1)
    y = D * (level_v / v)[:, None] * rng.uniform(0.0, 1.0, size=(D.shape[0], 1)) ** 0.1
    y = y[np.all((y >= problem.lower) & (y <= problem.upper), axis=1)]
    assert y.shape[0] > 5000
    assert np.all(y >= lo) and np.all(y <= hi)
    for j in range(n):
        exact = {s: lp_extent(T, level_v, problem.lower, problem.upper, j, s) for s in (1.0, -1.0)}
        for k, (box_lo, box_hi) in enumerate(boxes):
            for sign, b in ((1.0, box_hi[j]), (-1.0, -box_lo[j])):
                h = problem.upper[j] if sign > 0 else -problem.lower[j]
                factor = 1.002 if k == 0 else 16.0
                assert exact[sign] * (1 - 1e-9) <= b <= min(factor * exact[sign], h), (k, j, sign, b, exact[sign])
    # informative: the first vehicle's extent is far inside H
    assert hi[0] < 1e-2 * problem.upper[0]


def test_n4_twin_monolithic_is_verified_by_the_level_set_plan():
    """The issue-13 cross-check: the compositional proof implies a monolithic verified, here through the
    level-set plan (the face plan needed ub <= ~4e-11 of V's scale)."""
    case = separable_case(4, "holds")
    report = verify_certificate(case.certificate, VerifyOptions.of(strategy="monolithic", time_limit_s=120))
    dec = report.conditions["decrease"]
    assert report.verified and dec.status is Status.VERIFIED, dec.message
    assert "level-set plan" in dec.message and "level-set plan" in dec.proven.statement
    assert dec.proven.eps >= 0.9 * case.certificate.eps2
    assert dec.upper_bound is not None and dec.upper_bound <= dec.tolerance


@pytest.mark.slow
@pytest.mark.parametrize("vehicles", [3, 4, 5])
def test_spread_l1_decrease_just_below_the_limit_is_verified(vehicles):
    """N = 3: the face plan suffices (spread 4e-4); N = 4 (spread 8e-6): only the level-set plan proves the
    decrease; N = 5 (spread 1.6e-7): positivity too needs the block-box plan."""
    cert, T, M = spread_case(vehicles, True)
    assert induced_l1(T @ M @ np.linalg.inv(T)) <= 1 - cert.eps2  # holds, in closed form
    report = verify_certificate(cert, VerifyOptions.of(**NO_ATTACK))
    pos, dec = report.conditions["positivity"], report.conditions["decrease"]
    assert report.verified and dec.status is Status.VERIFIED, dec.message
    assert ("level-set plan" in dec.message) is (vehicles >= 4)
    assert ("block-box plan" in pos.message) is (vehicles >= 5)
    assert dec.proven is not None and dec.proven.eps >= 0.9 * cert.eps2
    assert pos.proven is not None and pos.proven.eps >= 0.9 * cert.eps1


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["holds", "pair-fails", "decrease-fails", "positivity-fails"])
def test_n5_twin_monolithic_agrees_with_the_closed_form(kind):
    """Spread 1.6e-8 (weights q^(i-1)): positivity by the block-box plan, decrease by the level-set plan."""
    case = separable_case(5, kind)
    report = verify_certificate(case.certificate, VerifyOptions.of(strategy="monolithic", **NO_ATTACK))
    pos, dec = report.conditions["positivity"], report.conditions["decrease"]
    if kind == "positivity-fails":
        assert pos.status is Status.VIOLATED and not report.verified
        assert case.certificate.eps1 * np.abs(pos.counterexample).sum() > Problem.from_certificate(
            expand(case.certificate)).V(np.asarray(pos.counterexample))[0]
        return
    assert pos.status is Status.VERIFIED, pos.message
    assert ("block-box plan" in pos.message) is (kind != "decrease-fails")  # that twin's q = 0.5: no spread
    if kind == "decrease-fails":
        assert dec.status is Status.VIOLATED and dec.max_violation > 0 and not report.verified
    else:  # pair-fails: the pair condition fails, the claim still holds
        assert dec.status is Status.VERIFIED and "level-set plan" in dec.message and report.verified


@pytest.mark.slow
@pytest.mark.parametrize("vehicles", [2, 3, 4, 5])
@pytest.mark.parametrize("attack", [True, False])
def test_spread_l1_decrease_just_above_the_limit_is_never_verified(vehicles, attack):
    cert, T, M = spread_case(vehicles, False)
    assert induced_l1(T @ M @ np.linalg.inv(T)) > 1 - cert.eps2  # fails, in closed form
    options = dict(time_limit_s=120) if attack else NO_ATTACK
    report = verify_certificate(cert, VerifyOptions.of(**options))
    dec = report.conditions["decrease"]
    assert not report.verified
    assert dec.status is Status.VIOLATED, dec.message  # a violation exists: it must be found
    x = np.asarray(dec.counterexample)
    value = np.abs(T @ (M @ x)).sum() - (1 - cert.eps2) * np.abs(T @ x).sum()  # closed form, float64
    assert value > 0 and value == pytest.approx(dec.max_violation, rel=1e-9)
    assert np.all(x >= np.asarray(cert.region.lower)) and np.all(x <= np.asarray(cert.region.upper))


@pytest.mark.slow
@pytest.mark.parametrize("s", SCALES)
@pytest.mark.parametrize("kind", ["holds", "decrease-fails"])
def test_n4_twin_verdicts_invariant_to_the_units_of_v(kind, s):
    case = separable_case(4, kind)
    cert = scale_v(expand(case.certificate), s)
    report = verify_certificate(cert, VerifyOptions.of(strategy="monolithic", **NO_ATTACK))
    want = {"positivity": Status.VERIFIED,
            "decrease": Status.VERIFIED if kind == "holds" else Status.VIOLATED}
    assert {k: r.status for k, r in report.conditions.items()} == want, report.conditions["decrease"].message
    if kind == "holds":
        assert "level-set plan" in report.conditions["decrease"].message


@pytest.mark.slow
def test_n4_twin_worst_mode():
    case = separable_case(4, "decrease-fails")
    report = verify_certificate(expand(case.certificate), VerifyOptions.of(mode="worst", **NO_ATTACK))
    dec = report.conditions["decrease"]
    assert dec.status is Status.VIOLATED and dec.max_violation > 0
    holds = verify_certificate(expand(separable_case(4, "holds").certificate),
                               VerifyOptions.of(mode="worst", **NO_ATTACK))
    assert holds.conditions["decrease"].status is Status.VERIFIED


def _clamped_spread(vehicles: int, holds: bool, fraction: float) -> Certificate:
    """``spread_case`` with the clamp at ``fraction`` of |u|'s max on the box: the loop is homogeneous only
    on a hole ``s * region`` with s about ``fraction``."""
    cert, _, _ = spread_case(vehicles, holds)
    u_max = 0.5 * float(np.abs(np.asarray(PAPER_GAINS)).sum())
    doc = json.loads(certificate_to_json(cert))
    doc["controller"]["output_bounds"] = {"lower": [-fraction * u_max], "upper": [fraction * u_max]}
    return Certificate.model_validate(doc)


@pytest.mark.slow
@pytest.mark.parametrize("fraction", [0.5, 0.15])  # slabs around the hole; a hole too small for slabs
def test_outside_the_hole_is_still_proven(monkeypatch, fraction):
    """With s < 1 the level-set plan covers only the hole: the region outside it must be solved too.  A
    level-set plan that (wrongly) proves everything must not hide the violation found outside the hole."""
    cert = _clamped_spread(4, False, fraction)
    problem = Problem.from_certificate(cert)
    s = homogeneous_scale(problem, "lp")
    assert 0.0 < s < 1.0
    real = level_set_mod.prove_level_set

    def blind(*args, **kwargs):
        out = real(*args, **kwargs)
        return dataclasses.replace(out, upper_bound=0.0, point=None, violation=None, proven=True)

    monkeypatch.setattr(level_set_mod, "prove_level_set", blind)
    # worst mode: the level-set plan runs even after the outside found a violation (prove mode stops there)
    dec = verify_certificate(cert, VerifyOptions.of(mode="worst", **NO_ATTACK)).conditions["decrease"]
    assert dec.status is Status.VIOLATED, dec.message
    assert "level-set plan" in dec.message and "outside the hole" in dec.message
    assert problem.violation("decrease", np.asarray(dec.counterexample))[0] > 0



def test_face_notes_stay_short_whatever_the_number_of_faces():
    """Issue 21 item 7: a note per face made a 12,664-character message at N = 100 (200 coordinates)."""
    failed = [(j, "time limit reached") for j in range(29, 200) for _ in range(2)] + [(3, "infeasible")]
    notes = block_box_mod._face_notes(failed, 400)
    assert notes == ("time limit reached on 342 of 400 faces (of x_29 to x_199)",
                     "infeasible on 1 of 400 faces (of x_3)")
    assert all("=" not in n for n in notes)  # no face coordinates: they are in the solver's units


def test_block_box_scales_are_described_without_units():
    scales = 4.0 * 2.0 ** np.repeat(np.arange(24), 8)
    text = describe_spread(scales)
    assert text == "24 half-widths, the largest 8.39e+06 times the smallest" and len(text) < 80
    assert describe_spread(np.full(6, 0.5)) == "one half-width for every coordinate"


@pytest.mark.slow
@pytest.mark.parametrize("name", ["platoon_n3", "platoon_n5"])
def test_raced_boxes_prove_what_the_tight_box_alone_proves(name):
    """Issue 34: with two workers the level-set MILP is raced in the tightened box and in the sampled box;
    the verdict and the ``proven`` claim are those of the tightened box alone (one worker), only the tree
    differs (platoon_n3: 3,193 nodes in the sampled box, 1,002 in the tightened one)."""
    cert = load_certificate(Path(__file__).resolve().parents[2] / "checkpoints" / f"{name}.json")
    raced = verify_certificate(cert, VerifyOptions.of(workers=2, attack_time_s=0)).conditions["decrease"]
    alone = verify_certificate(cert, VerifyOptions.of(workers=1, attack_time_s=0)).conditions["decrease"]
    assert raced.status is Status.VERIFIED and alone.status is Status.VERIFIED
    assert raced.proven == alone.proven and raced.proven.as_stated
    assert "raced in the level set's extents and in the sampled box" in raced.message
    assert "raced in" not in alone.message and "level-set plan" in alone.message


@pytest.mark.parametrize("wrong", ["none", "half", "raises"])
def test_a_wrong_or_missing_extent_never_shrinks_the_box_unproven(wrong, monkeypatch):
    """The tightened box is proven by the face MILPs, not trusted from the extents: extents that are missing,
    half the true ones (a box that would cut the level set) or that raise leave the sampled box alone, and
    the note says so."""
    import verifier.strategies.level_box as level_box

    cert, _, _ = spread_case(3, True)
    _, pn, level, _ = _box_inputs(cert)
    (tight, sampled), _ = outer_boxes(pn, pn.lower, pn.upper, level, VerifyOptions())
    real = level_box.extents

    def fake(*args, **kwargs):
        if wrong == "raises":
            raise ValueError("the box is not exact in these units")
        ext = real(*args, **kwargs)
        return None if wrong == "none" else (0.5 * ext[0], 0.5 * ext[1])

    monkeypatch.setattr(level_box, "extents", fake)
    boxes, notes = outer_boxes(pn, pn.lower, pn.upper, level, VerifyOptions())
    assert len(boxes) == 1 and np.array_equal(boxes[0][0], sampled[0]) and np.array_equal(boxes[0][1], sampled[1])
    assert any("sampled box kept" in n for n in notes)
    assert np.all(tight[1] <= sampled[1])  # where the extents are right, the box is the tighter one
