"""trainer.robust_joint, trainer.forms.joint_polytope and joint_oracle (issue 30): coupled robust polytopes,
checked against independent evidence (scipy LPs of a linear loop, the reachable set's support, simulation)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linprog

from trainer.forms.joint_closure import LEADERS, ClosureError, Hull, _groups, closure, leaders, loop_key
from trainer.forms.joint_oracle import JointLoop, Support, extents
from trainer.forms.joint_polytope import GrowSpec, closed_loop, grow, largest_start_scale, template
from trainer.forms.offsets_store import ResumeError, load_offsets, offsets_key
from trainer.robust_joint import AXIS_COS, closure_design, exact_check, follower_velocity_axes, main, without_axes
from trainer.robust_product import DesignError
from verifier.compiled.problem import CompiledNetwork
from verifier.model.certificate import ControllerNetwork
from verifier.model.joint_polytope import MAX_FACETS

ROOT = Path(__file__).resolve().parents[2]
DT = 0.1
K = (1.0, 4.0)


def linear_loop(vehicles: int, a_max: float, clamp: float = 50.0) -> JointLoop:
    doc = {"layers": [{"weight": [list(K)], "bias": None}], "output_bounds": {"lower": [-clamp], "upper": [clamp]}}
    return JointLoop(CompiledNetwork.from_model(ControllerNetwork.model_validate(doc)), vehicles, DT, a_max)


def perf_loop(vehicles: int, a_max: float = 1.0) -> JointLoop:
    """perf_n1's learned controller (clamp +-5 m/s^2) in the loop of N vehicles."""
    doc = json.loads((ROOT / "checkpoints" / "perf_n1.json").read_text())
    net = CompiledNetwork.from_model(ControllerNetwork.model_validate(doc["controller"]))
    return JointLoop(net, vehicles, DT, a_max)


def lp_max(c: np.ndarray, C: np.ndarray, b: np.ndarray) -> float:
    res = linprog(-c, A_ub=C, b_ub=b, bounds=[(None, None)] * C.shape[1], method="highs")
    assert res.status == 0
    return -float(res.fun)


@pytest.mark.parametrize("vehicles", [1, 2])
def test_a_linear_loop_design_is_invariant_by_an_independent_lp(vehicles: int) -> None:
    """u = K x_i (clamp far off): every facet's max of c_j F x over P (scipy's LP) plus the leader's share is
    at most b_j; P contains s * box and lies in the box; each offset is at least the support of the set
    reachable from s * box (a necessary condition for any invariant P containing it)."""
    loop = linear_loop(vehicles, 0.2)
    hw = np.array([2.0, 5.0] + [2.0, 2.0] * (vehicles - 1))
    C = template(loop, hw, terms=(0, 1, 2, 4, 8, 16), angles=8)
    s = 0.1
    design = grow(loop, C, s * np.abs(C) @ hw, hw, GrowSpec(max_rounds=400))
    assert design.fits, design.failure
    F, _ = closed_loop(np.array(K), vehicles, DT, loop.matrices)
    e = loop.matrices[2]
    b = design.b
    for c, bj in zip(C, b, strict=True):
        assert lp_max(c @ F, C, b) + abs(c @ e) * loop.a_max <= bj * (1.0 + 1e-7)
    assert np.all(s * np.abs(C) @ hw <= b * (1.0 + 1e-12))
    lo, hi = extents(C, b)
    assert np.all(np.maximum(-lo, hi) <= hw)
    # the reachable set from s * box: support max_t [h_box(c F^t) + a_max sum_(k<t) |c F^k e|]
    reach = s * np.abs(C) @ hw
    cF, acc = C.copy(), np.zeros(len(C))
    for _ in range(400):
        acc += np.abs(cF @ e) * loop.a_max
        cF = cF @ F
        reach = np.maximum(reach, s * np.abs(cF) @ hw + acc)
    assert np.all(b >= reach * (1.0 - 1e-6))


@pytest.mark.slow
def test_simulation_from_the_vertices_never_leaves_p() -> None:
    """perf_n1's learned controller (clamp active in P) at N = 1, s = 0.25, a_max = 1: points of P found by LPs
    in random directions, driven by adversarial leaders (constant, bang-bang, random +-a_max), stay in P
    (float64) for 300 steps, and the exact MILP check holds."""
    doc = json.loads((ROOT / "checkpoints" / "perf_n1.json").read_text())
    net = CompiledNetwork.from_model(ControllerNetwork.model_validate(doc["controller"]))
    loop = JointLoop(net, 1, DT, 1.0)
    hw = np.array([2.0, 5.0])
    C = template(loop, hw, terms=(0, 1, 2, 4, 8, 16, 32), angles=16)
    spec = GrowSpec()
    design = grow(loop, C, 0.25 * np.abs(C) @ hw, hw, spec)
    assert design.fits, design.failure
    b = design.b
    assert exact_check(loop, C, b, hw, spec.margin)["holds"]
    rng = np.random.default_rng(0)
    X = []
    for d in rng.normal(size=(60, 2)):
        res = linprog(-d, A_ub=C, b_ub=b, bounds=[(None, None)] * 2, method="highs")
        X.append(res.x * (1.0 - 1e-9))
    X = np.array(X)
    assert np.max(np.abs(loop.u(X))) >= 5.0 - 1e-12  # the clamp is active somewhere in P
    T = 300
    leaders = [np.full(T, 1.0), np.full(T, -1.0), np.sign(np.sin(np.arange(T) / 7.0) + 1e-9),
               rng.choice([-1.0, 1.0], T)]
    for a in leaders:
        Z = X.copy()
        for t in range(T):
            Z = loop.step(Z, a[t] * loop.a_max)
            assert np.all(b * (1.0 + 1e-9) >= Z @ C.T), f"left P at step {t}"


def test_bisection_finds_the_largest_start_scale_and_the_exact_check_holds() -> None:
    """A tiny box: the largest s is found below 1 (s * box inside P inside the box), the MILP check holds,
    and s a little above fails."""
    loop = linear_loop(1, 0.3)
    hw = np.array([0.6, 1.0])
    C = template(loop, hw, terms=(0, 1, 2, 4, 8), angles=8)
    spec = GrowSpec(max_rounds=400)
    s, design = largest_start_scale(loop, C, hw, spec, rel=2e-2)
    assert 0.05 < s < 1.0
    check = exact_check(loop, C, design.b, hw, spec.margin)
    assert check["holds"], check
    assert not grow(loop, C, min(1.0, s * 1.1) * np.abs(C) @ hw, hw, spec).fits


def test_cli_bad_input(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """One-line errors, exit 2: a missing file, a non-platoon file, bad flags."""
    out = tmp_path / "o.json"
    assert main([str(tmp_path / "missing.json"), "--a-max", "1", "--out", str(out)]) == 2
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"system": {"kind": "linear"}}))
    assert main([str(bad), "--a-max", "1", "--out", str(out)]) == 2
    cert = str(ROOT / "checkpoints" / "perf_n1.json")
    assert main([cert, "--a-max", "-1", "--out", str(out)]) == 2
    assert main([cert, "--a-max", "1", "--angles", "6", "--out", str(out)]) == 2
    assert main([cert, "--start-scale", "0.1", "--closure", "0.1", "--out", str(out)]) == 2
    assert main([cert, "--a-max", "1", "--far", "0.9", "--out", str(out)]) == 2
    assert main([cert, "--a-max", "1", "--closure", "0.1", "--max-facets", "8", "--out", str(out)]) == 2
    assert main([cert, "--a-max", "1", "--closure", "0.1", "--pair-span", "0", "--out", str(out)]) == 2
    assert main([cert, "--a-max", "1", "--resume", str(tmp_path / "r.npz"), "--out", str(out)]) == 2
    assert caplog.text.count("error:") == 9 and "Traceback" not in caplog.text
    assert not out.exists()


def test_the_closure_of_a_linear_loop_lies_inside_its_reachable_hull_and_designs_p() -> None:
    """u = K x_i: every closure offset is at most the support of the set reachable from s * box (the least
    convex invariant set containing it, for a linear loop), the closure contains s * box, and the design on
    its facets fits, contains s * box and passes the exact MILP check."""
    loop = linear_loop(1, 0.3)
    hw = np.array([0.6, 1.0])
    s = 0.3
    found = closure(loop, hw, s, rounds=3, steps=120)
    F, _ = closed_loop(np.array(K), 1, DT, loop.matrices)
    e = loop.matrices[2]
    reach, cF, acc = s * np.abs(found.C) @ hw, found.C.copy(), np.zeros(len(found.C))
    for _ in range(600):
        acc += np.abs(cF @ e) * loop.a_max
        cF = cF @ F
        reach = np.maximum(reach, s * np.abs(cF) @ hw + acc)
    assert np.all(found.b <= reach + 1e-9)
    assert np.all(found.b >= s * np.abs(found.C) @ hw - 1e-12)
    spec = GrowSpec(max_rounds=400)
    C = template(loop, hw, terms=(0, 1, 2, 4), angles=8)
    design, rows, record = closure_design(loop, C, hw, s, spec, 3)
    assert record["facets"] == len(rows) - len(C) and record["start_scale"] == s
    assert np.array_equal(rows[: len(C)], C) and len(rows) > len(C)
    assert design.fits and design.start_scale >= s * (1.0 - 1e-12)
    assert exact_check(loop, rows, design.b, hw, spec.margin)["holds"]


def test_the_closure_refuses_a_start_scale_whose_reachable_states_leave_the_box() -> None:
    """A leader bound the box cannot absorb: a kept state outside the box, named in one message."""
    loop = linear_loop(1, 3.0)
    with pytest.raises(ClosureError, match="no invariant set in the box contains 0.5 \\* box"):
        closure(loop, np.array([0.6, 1.0]), 0.5, rounds=2, steps=60)


def test_leader_sequences_are_bounded_and_distinct() -> None:
    seqs = leaders(200, 0.7)
    assert seqs.shape == (LEADERS, 200) and np.all(np.abs(seqs) == 0.7)
    assert len({row.tobytes() for row in seqs}) == LEADERS


def test_pairwise_and_merged_facets_contain_every_state_and_are_fewer() -> None:
    """``Hull.facets`` on random 6-D states: the full hull, the lifted 4-D hulls of consecutive vehicles and the
    merged facets all hold every state (C V <= b, each row a supporting plane: some state on it); the pairwise
    polytope has fewer rows than the 6-D hull, merging fewer still, and no two kept normals are within the angle."""
    rng = np.random.default_rng(3)
    hw = np.array([2.0, 5.0, 2.0, 2.0, 2.0, 2.0])
    V = rng.uniform(-1.0, 1.0, size=(150, 6)) * hw * np.array([1.0, 0.5, 1.0, 0.8, 0.6, 1.0])
    hull = Hull(hw)
    full, pairs, merged = hull.facets(V), hull.facets(V, pairs=True), hull.facets(V, pairs=True, merge_deg=20.0)
    for C, b in (full, pairs, merged):
        gap = b - np.max(V @ C.T, axis=0)
        assert np.all(gap >= -1e-9) and np.all(gap <= 1e-9)
        assert np.allclose(np.linalg.norm(C, axis=1), 1.0)
    assert len(merged[0]) < len(pairs[0]) < len(full[0])
    assert np.all(pairs[0][:, [0, 1]].any(axis=1) | pairs[0][:, [4, 5]].any(axis=1))
    assert not np.any(np.all(pairs[0][:, [0, 1]] != 0, axis=1) & np.all(pairs[0][:, [4, 5]] != 0, axis=1))
    Z = merged[0] * hw
    Z /= np.linalg.norm(Z, axis=1, keepdims=True)
    cos = Z @ Z.T
    np.fill_diagonal(cos, -1.0)
    assert cos.max() <= np.cos(np.radians(20.0)) + 1e-12


def test_pair_span_adds_the_hulls_of_vehicles_further_apart() -> None:
    """``span`` 2 at N = 3 adds the hull of (x_1, x_3) to the consecutive pairs': every row a supporting plane of
    V, the polytope a subset of the consecutive pairs' one (it keeps their rows), and some row reads x_1 and x_3
    but not x_2; at N = 5 span 2 makes 7 groups (4 consecutive, 3 two apart)."""
    rng = np.random.default_rng(4)
    hw = np.array([2.0, 5.0, 2.0, 2.0, 2.0, 2.0])
    V = rng.uniform(-1.0, 1.0, size=(150, 6)) * hw
    hull = Hull(hw)
    (C1, b1), (C2, b2) = hull.facets(V, pairs=True), hull.facets(V, pairs=True, span=2)
    gap = b2 - np.max(V @ C2.T, axis=0)
    assert np.all(np.abs(gap) <= 1e-9)
    nearest = np.argmin(np.linalg.norm(C1[:, None, :] - C2[None, :, :], axis=2), axis=1)
    assert len(C2) > len(C1) and np.allclose(C2[nearest], C1) and np.allclose(b2[nearest], b1)
    far = np.all(C2[:, [2, 3]] == 0, axis=1) & C2[:, [0, 1]].any(axis=1) & C2[:, [4, 5]].any(axis=1)
    assert far.any() and not (np.all(C1[:, [2, 3]] == 0, axis=1) & C1[:, [0, 1]].any(axis=1)
                              & C1[:, [4, 5]].any(axis=1)).any()
    assert len(_groups(10, True, 2)) == 7 and len(_groups(10, True)) == 4 and len(_groups(4, True, 3)) == 1


def test_facets_fit_the_most_rows_by_widening_the_merge() -> None:
    """``most``: the merged rows fit the cap (a wider angle than asked), each still a supporting plane of V and
    fewer than the plain merge's; a cap above the merged count changes nothing."""
    rng = np.random.default_rng(5)
    hw = np.array([2.0, 5.0, 2.0, 2.0])
    V = rng.uniform(-1.0, 1.0, size=(300, 4)) * hw
    hull = Hull(hw)
    merged, capped = hull.facets(V, merge_deg=5.0), hull.facets(V, merge_deg=5.0, most=40)
    assert len(capped[0]) <= 40 < len(merged[0])
    assert np.all(np.abs(capped[1] - np.max(V @ capped[0].T, axis=0)) <= 1e-9)
    same = hull.facets(V, merge_deg=5.0, most=len(merged[0]))
    assert np.array_equal(same[0], merged[0])


def test_a_merged_closure_design_with_the_boost_passes_the_exact_check() -> None:
    """A linear loop with merged closure facets and the over-relaxed iteration: fewer rows than the plain
    closure, the design fits, contains s * box and passes the exact MILP check."""
    loop = linear_loop(1, 0.3)
    hw = np.array([0.6, 1.0])
    C = template(loop, hw, terms=(0, 1, 2, 4), angles=8)
    spec = GrowSpec(max_rounds=400, boost=4.0)
    design, rows, record = closure_design(loop, C, hw, 0.3, spec, 3, merge_deg=10.0)
    plain = closure(loop, hw, 0.3, rounds=3)
    assert record["merge_deg"] == 10.0 and record["facets"] < len(plain.C)
    assert design.fits and design.start_scale >= 0.3 * (1.0 - 1e-12)
    assert exact_check(loop, rows, design.b, hw, spec.margin)["holds"]


def test_follower_velocity_axes_are_neutral_at_a_shared_clamp_and_can_be_left_out() -> None:
    """Where vehicle 1 and 2 are both at the clamp, e_v2 does not move (``JointLoop.step``, every leader), so the
    row ``e_v2 <= b`` has a maximiser on its own face; ``without_axes`` removes exactly the +-e_v2 rows of a
    template (and nothing at N = 1)."""
    loop = linear_loop(2, 1.0, clamp=5.0)
    x = np.array([[0.5, 1.5, 1.6, 0.9]])  # K = (1, 4): u_1 = 6.5, u_2 = 5.2, both clamped to 5
    assert np.all(loop.u(x) == 5.0)
    for a0 in (-1.0, 0.0, 1.0):
        assert loop.step(x, a0)[0, 3] == x[0, 3]
    hw = np.array([2.0, 5.0, 2.0, 2.0])
    C = template(loop, hw, terms=(0, 1, 2), angles=8)
    axes = follower_velocity_axes(2)
    kept = without_axes(C, axes)
    gone = np.max(np.abs(C[:, list(axes)]), axis=1) >= AXIS_COS
    assert axes == (3,) and gone.sum() == 2 and len(kept) == len(C) - 2
    assert not np.any(np.all(np.isclose(np.abs(kept), np.eye(4)[3]), axis=1))
    assert follower_velocity_axes(1) == () and without_axes(C, ()) is C



def test_the_cheap_rounds_witness_follows_the_maximiser_within_its_linear_region() -> None:
    """``support(lower=True, witness=W)``, W the exact maximisers over a smaller P (perf_n1's loop at N = 2, the
    clamp active): every facet's value at least the plain cheap value, at most the exact MILP support (to the
    LP's tolerance: a point of P), and closer to it; some facets gain (their LP point falls short)."""
    loop = perf_loop(2)
    hw = np.array([2.0, 5.0, 2.0, 2.0])
    C = template(loop, hw, terms=(0, 1, 2, 4), angles=8)
    small, big = 0.4 * np.abs(C) @ hw, 0.45 * np.abs(C) @ hw
    W = loop.support(C, small, exact=True).points
    plain = loop.support(C, big, lower=True).h
    moved = loop.support(C, big, lower=True, witness=W).h
    exact = loop.support(C, big, exact=True).h
    assert np.all(moved >= plain) and np.all(moved <= exact + 1e-6 * big)
    assert np.max(exact - moved) < np.max(exact - plain) and np.any(moved > plain + 1e-9)


def test_tangent_slopes_are_supergradients_of_a_linear_loop_and_patterned_where_the_clamp_acts() -> None:
    """``support(tangent=True)``'s ``duals``: on a linear loop (no binaries: the LP is the loop) h is concave in b,
    so every row is a supergradient, ``h(b + d) <= h(b) + L d`` for every d (checked by exact supports at random
    d of both signs); on perf_n1's clamped loop at N = 2 they are finite, >= 0 (P's rows only relax as b grows)
    and differ from the relaxation's multipliers where the clamp acts."""
    loop, hw = linear_loop(2, 0.3), np.array([0.6, 1.0, 0.6, 1.0])
    C = template(loop, hw, terms=(0, 1, 2, 4), angles=8)
    b = 0.45 * np.abs(C) @ hw
    sup = loop.support(C, b, tangent=True)
    rng = np.random.default_rng(0)
    for _ in range(3):
        d = 0.05 * b * rng.uniform(-1.0, 1.0, len(b))
        assert np.all(loop.support(C, b + d, exact=True).h <= sup.h + sup.duals @ d + 1e-7 * b)
    loop, hw = perf_loop(2), np.array([2.0, 5.0, 2.0, 2.0])
    C = template(loop, hw, terms=(0, 1, 2, 4), angles=8)
    b = 0.45 * np.abs(C) @ hw
    tangent, relaxed = loop.support(C, b, tangent=True).duals, loop.support(C, b).duals
    assert tangent.shape == relaxed.shape == (len(C), len(C)) and np.all(np.isfinite(tangent))
    assert np.all(tangent >= -1e-9) and np.max(np.abs(tangent - relaxed)) > 1e-3


def test_policy_iteration_steps_design_a_p_that_passes_the_exact_check() -> None:
    """``GrowSpec(newton=True)`` on perf_n1's loop at N = 1, s 0.3 (the closure's rows): P fits in no more rounds
    than the plain iteration (measured: 3 against 9) and passes the exact check; it contains ``s * box``."""
    loop, hw, s = perf_loop(1), np.array([2.0, 5.0]), 0.3
    C = template(loop, hw, terms=(0, 1, 2, 4), angles=16)
    plain, rows, _ = closure_design(loop, C, hw, s, GrowSpec(far=1.002), 6, merge_deg=8.0)
    newton = closure_design(loop, C, hw, s, GrowSpec(far=1.002, newton=True), 6, merge_deg=8.0)[0]
    assert newton.fits and newton.rounds <= plain.rounds and newton.start_scale >= s - 1e-12
    assert exact_check(loop, rows, newton.b, hw, GrowSpec.margin)["holds"]


def test_a_cached_closure_is_read_back_for_its_loop_only(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``closure_design(cache=F)``: the first call writes F, the second reads it (the closure is not run again:
    the same rows and design), and another loop or setting is refused with a message naming F."""
    loop, hw, s = linear_loop(1, 0.3), np.array([0.6, 1.0]), 0.3
    C = template(loop, hw, terms=(0, 1, 2, 4), angles=8)
    spec, cache = GrowSpec(max_rounds=400), tmp_path / "closure.npz"
    first = closure_design(loop, C, hw, s, spec, 3, cache=cache)
    assert cache.exists() and not (tmp_path / "closure.npz.part").exists()

    def no_closure(*args: object, **kwargs: object) -> None:
        raise AssertionError("the closure ran again")

    monkeypatch.setattr("trainer.robust_joint.closure", no_closure)
    second = closure_design(loop, C, hw, s, spec, 3, cache=cache)
    assert np.array_equal(first[1], second[1]) and np.array_equal(first[0].b, second[0].b)
    for other in (dict(loop=linear_loop(1, 0.31)), dict(s=0.29)):
        args = {"loop": loop, "s": s} | other
        with pytest.raises(ClosureError, match="closure.npz holds the closure of another loop"):
            closure_design(args["loop"], C, hw, args["s"], spec, 3, cache=cache)
    cache.write_text("not an npz")
    with pytest.raises(ClosureError, match="is not a cached closure"):
        closure_design(loop, C, hw, s, spec, 3, cache=cache)


def test_a_stopped_fixed_point_resumes_from_its_kept_offsets(tmp_path: Path) -> None:
    """``closure_design(resume=F)``: a finished design leaves its accepted offsets in F (a rerun accepts them in one
    round); a design stopped after 3 rounds leaves its offsets and their rounds, and a rerun starts from them
    (offsets at least the kept ones) and keeps counting, under other iteration settings too (``lam``); another
    design's file (other rows) or a file that is not one is refused with a message naming F."""
    loop, hw, s = linear_loop(1, 0.3), np.array([0.6, 1.0]), 0.3
    C = template(loop, hw, terms=(0, 1, 2, 4), angles=8)
    done = tmp_path / "done.npz"
    fresh = closure_design(loop, C, hw, s, GrowSpec(max_rounds=400), 3, resume=done)[0]
    again = closure_design(loop, C, hw, s, GrowSpec(max_rounds=400), 3, resume=done)[0]
    assert fresh.rounds > 5 and again.rounds == 1 and np.array_equal(again.b, fresh.b)
    resume = tmp_path / "offsets.npz"
    with pytest.raises(DesignError, match="no fixed point after 3 rounds"):
        closure_design(loop, C, hw, s, GrowSpec(max_rounds=3), 3, resume=resume)
    rows = closure_design(loop, C, hw, s, GrowSpec(max_rounds=400), 3)[1]
    key = offsets_key(loop_key(loop, s=s, rounds=3, pairs=None, merge_deg=0.0, span=1, most=MAX_FACETS - len(C),
                               half_widths=hw.tolist()), rows)
    kept = load_offsets(resume, key, len(rows))
    assert kept is not None and kept[1] == 3 and not (tmp_path / "offsets.npz.part").exists()
    resumed, _, record = closure_design(loop, C, hw, s, GrowSpec(max_rounds=400), 3, resume=resume)
    assert resumed.fits and np.all(resumed.b >= kept[0]) and record["resumed_after_rounds"] == 3
    assert load_offsets(resume, key, len(rows))[1] == 3 + resumed.rounds - 1
    assert closure_design(loop, C, hw, s, GrowSpec(lam=0.999, max_rounds=400), 3, resume=resume)[0].fits
    with pytest.raises(ResumeError, match="offsets.npz holds the offsets of another design"):
        closure_design(loop, C[:-1], hw, s, GrowSpec(max_rounds=400), 3, resume=resume)
    with pytest.raises(ResumeError, match="not 5 finite positive"):
        load_offsets(resume, key, 5)
    resume.write_text("not an npz")
    with pytest.raises(ResumeError, match="is not a resume file"):
        closure_design(loop, C, hw, s, GrowSpec(max_rounds=400), 3, resume=resume)


def test_the_design_rounds_cutoff_keeps_every_maximum_above_it() -> None:
    """``support(cutoff=t)`` on perf_n1's loop at N = 2 (the clamp active): where the exact support exceeds
    t_j the value is the exact one (to the solver's resolution); elsewhere it is at most t_j (a lower bound,
    the LP point's value); the cutoff sits inside the facets' range, so both cases occur."""
    loop = perf_loop(2)
    hw = np.array([2.0, 5.0, 2.0, 2.0])
    C = template(loop, hw, terms=(0, 1, 2, 4), angles=8)
    b = 0.45 * np.abs(C) @ hw
    exact = loop.support(C, b, exact=True).h
    lp = loop.support(C, b).h
    t = np.where(np.arange(len(C)) % 2 == 0, 0.999 * exact, 1.001 * exact)
    cut = loop.support(C, b, cutoff=t).h
    loose = lp > loop.support(C, b, lower=True).h + 1e-9
    assert loose.any()
    above = exact > t
    assert np.allclose(cut[above], exact[above], rtol=1e-6, atol=1e-9)
    assert np.all(cut[~above] <= t[~above] + 1e-6) and np.all(cut <= exact + 1e-6)


def test_the_cutoff_leaves_an_enumerated_model_exact() -> None:
    """A model the solver enumerates (``verifier.solvers.enumeration.enumerates``; the linear law clamped, N = 2,
    the clamp active) is enumerated whatever the cutoff: every value the exact support's."""
    loop = linear_loop(2, 1.0, clamp=5.0)
    hw = np.array([2.0, 5.0, 2.0, 2.0])
    C = template(loop, hw, terms=(0, 1, 2, 4), angles=8)
    b = 0.6 * np.abs(C) @ hw
    exact = loop.support(C, b, exact=True).h
    assert np.allclose(loop.support(C, b, cutoff=1.001 * exact).h, exact, rtol=1e-7, atol=1e-9)


def test_grouped_milps_give_the_full_models_maxima_and_hold_fewer_binaries() -> None:
    """The linear law clamped to +-5 at N = 4, the clamp active on P: each facet's MILP holds only the copies its
    objective reads; the maxima equal those of the model with all four copies (``_milp_values`` on it), and a
    facet over one vehicle's state reads at most two copies (4 binaries, not 8)."""
    from trainer.forms.joint_oracle import _milp_values

    loop = linear_loop(4, 1.0, clamp=5.0)
    hw = np.tile([2.0, 5.0], 4)
    rng = np.random.default_rng(5)
    C = np.vstack([np.eye(8), -np.eye(8), rng.standard_normal((6, 8))])
    b = 0.6 * np.abs(C) @ hw
    lo, hi = extents(C, b)
    grouped = loop.support(C, b, exact=True, bounds=(lo, hi))
    milp, nxt = loop._model(C, b, lo, hi)
    n = milp.num_cols
    full, _ = _milp_values(milp, [(c @ nxt.padded(n), float(c @ nxt.const)) for c in C])
    assert np.allclose(grouped.h, full + loop.leader_share(C), rtol=1e-9, atol=1e-9)
    assert np.all(grouped.points @ C.T - b <= 1e-6)  # every point in P
    one, _ = loop._model(C, b, lo, hi, (1, 2))
    assert milp.num_binaries == 8 and one.num_binaries == 4
    ev3 = 5  # e_v3's row reads u_2 and u_3 only
    assert set(np.flatnonzero(C[ev3] @ loop.matrices[1])) == {1, 2}


class _ScalarLoop:
    """A stand-in for ``JointLoop`` whose support is one function of each facet's own offset, ``h_j = g(b_j)``
    (monotone), so that the fixed point and where an Aitken step lands are known by hand."""

    def __init__(self, g) -> None:
        self.g = g

    def leader_share(self, C: np.ndarray) -> np.ndarray:
        return np.zeros(C.shape[0])

    def support(self, C: np.ndarray, b: np.ndarray, **_: object) -> Support:
        return Support(self.g(np.asarray(b, dtype=np.float64)), np.zeros((C.shape[0], 2)))


def test_an_overshooting_aitken_step_is_undone_and_a_good_one_kept(caplog: pytest.LogCaptureFixture) -> None:
    """h = 0.02 + 0.98 b (the steps' ratio 0.98 / lam from the start) lets the Aitken step after round 7 jump to
    the affine fixed point b = 0.02 / (lam - 0.98) at once; where h flattens at b 0.2 (true fixed point
    0.216 / lam) and turns to 1.3 b above 0.5, that same jump (to about 1) lands where every facet's image grows:
    it must be undone, and the plain steps then reach the fixed point, which the design accepts."""
    C = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    hw = np.array([2.0, 2.0])
    floor = np.full(4, 0.02)
    spec = GrowSpec(max_rounds=400)

    affine = grow(_ScalarLoop(lambda b: 0.02 + 0.98 * b), C, floor, hw, spec)
    assert affine.fits and affine.rounds <= 12  # the plain iteration alone needs hundreds of rounds
    assert np.allclose(affine.b, 0.02 / (spec.lam - 0.98), rtol=1e-3)

    def bent(b: np.ndarray) -> np.ndarray:
        return np.where(b > 0.5, 1.3 * b, 0.02 + 0.98 * np.minimum(b, 0.2))

    with caplog.at_level("INFO", logger="trainer.forms.joint_polytope"):
        design = grow(_ScalarLoop(bent), C, floor, hw, spec)
    assert any("undone" in r.getMessage() for r in caplog.records)
    assert design.fits, design.failure
    assert np.all(design.b < 0.5) and np.all(bent(design.b) <= spec.lam_accept * design.b)
    assert np.allclose(design.b, 0.216 / spec.lam, rtol=1e-3)
