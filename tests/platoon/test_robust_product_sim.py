"""bench/robust_product_sim.py against independent evidence: product sets of linear loops invariant by construction
(``robust_product_cases``, re-checked by LPs) pass and the LP's one-step worst case is what the simulation
reaches; sets too small fail naming the vehicle; the worst-case leader reaches the l1 bound of
``verifier.claims.disturbance_gain.gains``; the loop is the verifier's ``Problem.f_disturbed``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bench import robust_product_sim as sim
from bench.robust_product_set import ProductSet, load
from tests.platoon.robust_product_cases import case, invariance_gap, u_gain
from verifier.claims.disturbance_gain import gains
from verifier.compiled.problem import Problem
from verifier.model.certificate_io import parse_certificate

ROOT = Path(__file__).resolve().parents[2]
K = (1.2, 8.0)


def _write(tmp_path: Path, N: int, scale: float = 1.0, a_max: float = 1.0, edit=None) -> Path:
    doc = case(ROOT / "checkpoints" / f"start_n{N}.json", a_max, scale)
    if edit is not None:
        edit(doc)
    path = tmp_path / f"case_n{N}_{scale:g}.json"
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize("N", [1, 2])
def test_an_invariant_set_passes_and_the_simulation_reaches_the_lp_worst_step(tmp_path, N):
    path = _write(tmp_path, N)
    loaded = load(path)
    gap = invariance_gap(K, 0.1, loaded.product.facets, loaded.product.offsets, 1.0)
    assert gap < 0.0  # robust invariant by the LPs, with a margin
    report, *_ = sim.check(loaded, 300, 0)
    assert not report["left_P"] and report["states_outside_box"] == 0
    # the LP's worst one step (over P_i's vertices and |w| <= W_i) is attained from a vertex under +-a_max
    assert report["max_ratio"] == pytest.approx(gap, abs=1e-9)
    groups = report["per_start_group"]
    assert max(g["max_ratio"] for g in groups.values()) == report["max_ratio"]
    assert groups["origin"]["max_ratio"] < report["max_ratio"]  # the origin starts deep inside P
    assert sim.main([str(path), "--steps", "200"]) == 0


def test_chunks_change_nothing(tmp_path, monkeypatch):
    loaded = load(_write(tmp_path, 2, scale=0.8))
    whole, *_ = sim.check(loaded, 120, 0, max_starts=120)  # 120 of the starts (every group kept): 5 chunks below
    monkeypatch.setattr(sim, "CHUNK", 16 * 2 * 37)  # 37 trajectories a chunk: leaders split across chunks
    parts, *_ = sim.check(loaded, 120, 0, max_starts=120)
    assert parts == whole and whole["left_P"]


def test_a_set_too_small_fails_and_names_vehicle_and_step(tmp_path, capsys):
    path = _write(tmp_path, 1, scale=0.5)
    report, *_ = sim.check(load(path), 200, 0)
    assert report["left_P"] and report["max_ratio"] > 0.5
    e = report["first_exit"]
    assert e["vehicle"] == 1 and e["step"] >= 1 and e["ratio"] > sim.TOL
    assert sim.main([str(path), "--steps", "200"]) == 1
    assert "LEFT P: vehicle 1 at step" in capsys.readouterr().out


def test_only_vehicle_2_too_small_names_vehicle_2(tmp_path, capsys):
    def shrink_second(doc):
        b = np.asarray(doc["robust_set"]["offsets"])
        b[1] *= 0.6
        doc["robust_set"]["offsets"] = b.tolist()

    path = _write(tmp_path, 2, edit=shrink_second)
    report, *_ = sim.check(load(path), 300, 0)
    rows = report["per_vehicle"]
    assert rows[0]["max_ratio"] <= 0.0 < rows[1]["max_ratio"]
    assert report["first_exit"]["vehicle"] == 2
    assert sim.main([str(path), "--steps", "300"]) == 1
    assert "LEFT P: vehicle 2" in capsys.readouterr().out


def test_the_worst_case_leader_reaches_the_l1_bound(tmp_path):
    loaded = load(_write(tmp_path, 2))
    loop = loaded.loop
    _, G_lin, T = sim.impulse(loop)
    G, _ = gains(K, 0.1, 2)
    assert np.allclose(G_lin, G)
    seqs = sim.leaders(loop, T, 0, np.array(K))
    worst = np.stack([seqs[f"worst-case v{i + 1} (-)"] for i in range(2)])
    out = sim.simulate(loop, loaded.product, np.zeros((1, 2, 2)), worst, [0, 1])
    reached = -out.envelopes[[0, 1], -1, [0, 1], 0]  # e_p,i(T) under vehicle i's own worst leader
    assert T < sim.MAX_STEPS
    assert np.all(reached >= sim.GAIN_SHARE * G - 1e-12) and np.all(reached <= G * (1 + 1e-12))
    # the l1 bound holds for every leader: no trajectory from the origin exceeds a_max G_i
    seqs = np.stack(list(seqs.values()))
    all_out = sim.simulate(loop, loaded.product, np.zeros((1, 2, 2)), seqs, [0, 1])
    assert np.all(np.abs(all_out.envelopes[..., :]).max(axis=(0, 1, 3)) <= G * (1 + 1e-12))


def test_the_loop_is_the_verifiers_model(tmp_path):
    path = _write(tmp_path, 2)
    loop = load(path).loop
    doc = json.loads(path.read_text())
    doc.pop("robust_set")
    problem = Problem.from_certificate(parse_certificate(doc))
    rng = np.random.default_rng(3)
    X = rng.uniform(problem.lower, problem.upper, size=(50, 4))
    a0 = rng.uniform(-1.0, 1.0, size=50)
    D = np.zeros((50, problem.disturbance.bound.shape[0]))
    D[:, 0] = a0
    assert np.allclose(loop.step(X.reshape(50, 2, 2), a0).reshape(50, 4), problem.f_disturbed(X, D), atol=1e-12)


def test_start_scale_and_vertices_by_hand():
    box = ProductSet(np.array([[0.5, 0.0], [-0.5, 0.0], [0.0, 0.2], [0.0, -0.2], [1.0, 1.0]]),
                     np.array([[0.5, 0.5, 0.5, 0.5, 10.0]]))  # |e_p| <= 1, |e_v| <= 2.5, e_p + e_v <= 10
    assert box.start_scale(np.array([-2.0, -5.0]), np.array([2.0, 5.0])) == pytest.approx(0.5)
    V = box.vertices(0)
    assert sorted(map(tuple, np.round(V, 12))) == [(-1.0, -2.5), (-1.0, 2.5), (1.0, -2.5), (1.0, 2.5)]
    assert box.spacing_bounds(0) == (-1.0, 1.0)
    X = box.sample(500, np.random.default_rng(0))
    assert np.all(box.ratio(X) <= 0.0) and X[..., 0].min() < -0.9 and X[..., 1].max() > 2.2


@pytest.mark.parametrize("edit, words", [
    (lambda d: d.pop("robust_set"), "no robust_set"),
    (lambda d: d["robust_set"].update(offsets=[[1.0, 1.0]]), "offsets must be N x"),
    (lambda d: d["robust_set"].update(kind="ellipsoid"), "robust_set.kind"),
    (lambda d: d["robust_set"].update(facets=[[1.0, 0.0], [-1.0, 0.0]], offsets=[[1.0, 1.0]]), "unbounded"),
    (lambda d: d["robust_set"]["offsets"][0].__setitem__(0, -1.0), "origin must be inside P"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, edit, words):
    path = _write(tmp_path, 1, edit=edit)
    assert sim.main([str(path), "--steps", "10"]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and len(err.splitlines()) == 1


def test_figure_and_curve(tmp_path):
    path = _write(tmp_path, 1)
    png, out = tmp_path / "fig.png", tmp_path / "out.json"
    assert sim.main([str(path), "--steps", "100", "--figure", str(png), "--curve", "0.5", "3.0", "--bisect", "4",
                     "--curve-steps", "200", "--json", str(out)]) == 0
    assert png.stat().st_size > 10_000
    rows = json.loads(out.read_text())["curve"][0]["rows"]
    # from the origin a constant leader a settles the spacing error at a / k_p: 3 / 1.2 = 2.5 m > 2 m, so no
    # start scale is safe at a = 3; at a = 0.5 (0.42 m) some is
    assert rows[0][1] > 0.0 and rows[1][1] == 0.0


def test_subsample_keeps_the_origin_and_every_group():
    rng = np.random.default_rng(0)
    groups = {"corners": rng.normal(size=(100, 3, 2)), "vertices": rng.normal(size=(20, 3, 2)),
              "origin": np.zeros((1, 3, 2))}
    few = sim.subsample(groups, 12, 0)
    assert {k: len(v) for k, v in few.items()} == {"corners": 9, "vertices": 2, "origin": 1}
    assert all(any(np.array_equal(x, y) for y in groups[k]) for k, v in few.items() for x in v)
    assert sim.subsample(groups, 0, 0) is groups and sim.default_max_starts(10) == 0
    assert sim.default_max_starts(100) == sim.LARGE_N_STARTS


def test_vertices_and_start_scale_match_the_verifiers_polygons(tmp_path):
    from verifier.compiled.polygons import polygon_vertices

    # (a P_i that repeats a half-plane, as the pooled facets of N >= 2 here do, makes the verifier's hull solve
    # 2 x 2 systems of two equal lines: points about 1e-4 outside P_i; reported, not this test's job)
    rng = np.random.default_rng(5)
    t = np.sort(rng.uniform(0.0, 2.0 * np.pi, 12)) + np.linspace(0.0, 2.0 * np.pi, 12, endpoint=False)
    C = np.stack([np.cos(t), 3.0 * np.sin(t)], axis=1)
    for P in (ProductSet(C, rng.uniform(0.5, 2.0, size=(3, 12))), load(_write(tmp_path, 1)).product):
        for i in range(P.vehicles):
            mine = np.unique(np.round(P.vertices(i), 9), axis=0)
            theirs = np.unique(np.round(polygon_vertices(P.facets, P.offsets[i]), 9), axis=0)
            assert mine.shape == theirs.shape and np.allclose(mine, theirs, atol=1e-9)
    loaded = load(_write(tmp_path, 2))
    p, loop = loaded.product, loaded.loop
    # s* by hand: P_1 = {|e_p| <= 2, |K x| <= kappa_1 = 1.1 a_max sum_t |K F^t B|} (robust_product_cases), whose
    # K rows bind on the box (+-2, +-5): s* = kappa_1 / (1.2 * 2 + 8 * 5); vehicle 2 (box +-2, +-2) binds later
    assert p.start_scale(loop.lower.ravel(), loop.upper.ravel()) == pytest.approx(
        1.1 * u_gain(np.array(K), 0.1) / 42.4, rel=1e-9)


def test_the_gap_with_a_declared_headway(tmp_path, capsys):
    path = _write(tmp_path, 1, edit=lambda d: d["system"].update(headway=3.0, min_gap=0.25))
    report, *_ = sim.check(load(path), 50, 0)
    assert report["headway_m"] == 3.0 and report["declared_min_gap_m"] == 0.25
    assert report["min_gap_m"] == pytest.approx(3.0 + report["min_spacing_error_m"])
    assert report["per_vehicle"][0]["min_gap_m"] == pytest.approx(3.0 - 2.0)  # P_1 reaches e_p = -2 m
    assert sim.main([str(path), "--steps", "50"]) == 0
    assert "smallest gap 1.0000 m (headway 3 m, declared minimum gap 0.25 m);" in capsys.readouterr().out
    path = _write(tmp_path, 1, edit=lambda d: d["system"].update(headway=2.1, min_gap=0.25))
    assert sim.main([str(path), "--steps", "50"]) == 0  # the exit code is P's: the gap is reported
    assert "(headway 2.1 m, declared minimum gap 0.25 m): BELOW the declared minimum gap" in capsys.readouterr().out


def test_the_verifier_and_the_simulation_agree_on_a_shrunk_polygon(tmp_path):
    """main's robust_lin_hw5 (verified) with vehicle 3's offsets x 0.97: the verifier's float64 counterexample
    and the simulation both name vehicle 3; the file itself never leaves P."""
    from verifier.model.certificate_io import load_certificate
    from verifier.options import VerifyOptions
    from verifier.verify import verify_certificate

    base = ROOT / "checkpoints" / "robust_lin_hw5.json"
    assert sim.main([str(base), "--steps", "30", "--max-starts", "200"]) == 0
    doc = json.loads(base.read_text())
    doc["robust_set"]["offsets"][2] = [0.97 * b for b in doc["robust_set"]["offsets"][2]]
    path = tmp_path / "shrunk.json"
    path.write_text(json.dumps(doc))
    report = verify_certificate(load_certificate(path), VerifyOptions.of(attack_time_s=0.0))
    inv = report.conditions["robust_set_invariance"]
    assert not report.verified and inv.status.value == "violated" and "vehicle 3" in inv.message
    out, *_ = sim.check(load(path), 30, 0, max_starts=200)
    assert out["left_P"] and out["first_exit"]["vehicle"] == 3
