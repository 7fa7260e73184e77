"""bench/robust_convex_floor.py (issue 30): the floor of every convex robust invariant set containing s * box,
against independent evidence: a committed robust polytope contains it, a linear loop's closed-form support bounds
it, and a start scale past the box leaves it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linprog

from bench import robust_convex_floor as cf
from trainer.forms.joint_oracle import JointLoop
from trainer.robust_product import read_setting
from verifier.compiled.problem import CompiledNetwork
from verifier.model.certificate import ControllerNetwork

ROOT = Path(__file__).resolve().parents[2]


COMMITTED = ROOT / "checkpoints" / "robust_closure_lin_n2.json"
"""P invariant for |a_0| <= 1 at s* 0.3 (proven by CI's check): every floor point at 0.3 must lie in it."""


def _committed_loop() -> tuple[JointLoop, np.ndarray]:
    """COMMITTED's clamped loop under |a_0| <= 1 and its box's half-widths (2N,)."""
    setting = read_setting(COMMITTED)
    return JointLoop(setting.loop.net, setting.vehicles, setting.loop.dt, 1.0), setting.half_widths.reshape(-1)


def _committed_reach() -> np.ndarray:
    """COMMITTED's P: its extent along every coordinate as a share of the half-widths (2N,), by scipy LPs."""
    doc = json.loads(COMMITTED.read_text())
    C = np.asarray(doc["robust_set"]["facets"], dtype=np.float64)
    b = np.asarray(doc["robust_set"]["offsets"], dtype=np.float64)
    _, hw = _committed_loop()
    return np.array([-linprog(-c, A_ub=C, b_ub=b, bounds=[(None, None)] * C.shape[1], method="highs").fun
                     for c in np.eye(C.shape[1])]) / hw


def test_a_committed_robust_polytope_contains_the_floor_at_its_start_scale() -> None:
    """Every floor point is in every convex robust invariant set containing 0.3 * box, so the floor's reach is
    within COMMITTED's extents."""
    loop, hw = _committed_loop()
    ext, left = cf.floor(loop, hw, 0.3, rounds=8, directions=800)
    assert not left
    reach = _committed_reach()
    assert np.all(ext <= reach * (1 + 1e-9)), f"the floor {ext} beyond P's {reach}"
    assert ext[0] >= 0.3  # the start box's corners are kept


def _linear(vehicles: int, a_max: float) -> JointLoop:
    doc = {"layers": [{"weight": [[1.2, 8.0]], "bias": None}], "output_bounds": {"lower": [-1e6], "upper": [1e6]}}
    return JointLoop(CompiledNetwork.from_model(ControllerNetwork.model_validate(doc)), vehicles, 0.1, a_max)


def test_a_linear_loops_floor_stays_below_its_closed_form_support_and_nears_it() -> None:
    """u = 1.2 e_p + 8 e_v unclamped, N = 1, a start box of 1e-6 of the box: the smallest convex robust invariant set
    is the minimal RPI set, whose reach along e_p is ``a_max sum_t |e_p^T F^t e|`` (F the closed loop, e the
    leader's column). The floor never exceeds it and, with long rounds, comes within 1% of it (0.4164 against
    0.4167 m)."""
    a_max, hw = 0.5, np.array([2.0, 5.0])
    loop = _linear(1, a_max)
    A, B, e = loop.matrices
    F = A + B @ np.array([[1.2, 8.0]])
    v, total = e.copy(), 0.0
    for _ in range(4000):
        total += abs(v[0])
        v = F @ v
    ext, left = cf.floor(loop, hw, 1e-6, rounds=12, steps=40, directions=400)
    assert not left
    assert ext[0] * hw[0] <= a_max * total * (1 + 1e-9)
    assert ext[0] * hw[0] >= 0.99 * a_max * total


@pytest.mark.parametrize("s, leaves", [(0.6, True), (0.2, False)])
def test_the_cli_says_whether_the_floor_leaves_the_box(s: float, leaves: bool, capsys) -> None:
    assert cf.main([str(COMMITTED), "--a-max", "1", "--start-scale", str(s),
                    "--rounds", "4", "--directions", "300"]) == 0
    out = capsys.readouterr().out
    assert ("LEAVES the box" in out) is leaves


def test_bad_flags_are_one_line_and_exit_2(capsys, tmp_path: Path) -> None:
    cert = str(COMMITTED)
    assert cf.main([cert, "--a-max", "1"]) == 2  # neither --start-scale nor --bisect
    assert cf.main([str(tmp_path / "missing.json"), "--a-max", "1", "--start-scale", "0.3"]) == 2
    err = capsys.readouterr().err
    assert "exactly one of" in err and "cannot read" in err


def test_the_hull_images_of_a_linear_loop_are_its_best_vertex_images() -> None:
    """u = 1.2 e_p + 8 e_v unclamped, N = 2: f is affine, so over the hull of V the maximum of ``d . f(x, a_0)``
    lies at a vertex; the MILP's image must reach the best vertex image in every direction (within the LP's
    tolerance) and never exceed it (it is the image of a convex combination)."""
    loop = _linear(2, 1.0)
    rng = np.random.default_rng(3)
    V = rng.uniform(-1.0, 1.0, (40, 4)) * np.array([0.6, 1.5, 0.6, 1.5])
    D = rng.standard_normal((30, 4))
    images = cf.hull_images(loop, V, D)
    assert images.shape == (30, 4)
    _, _, e = loop.matrices
    best = np.array([max((loop.step(V, np.sign(d @ e) * 1.0) @ d).max(), (loop.step(V, -np.sign(d @ e)) @ d).max())
                     for d in D])
    got = np.einsum("ij,ij->i", images, D)
    scale = np.abs(D) @ np.abs(V).max(axis=0)
    assert np.all(got <= best + 1e-12 * scale)
    assert np.all(got >= best - 1e-7 * scale)


def test_the_exact_rounds_keep_the_sampled_floor() -> None:
    """COMMITTED's loop (clamped) at s 0.3: exact rounds only add points (the reach never falls below the sampled
    floor's) and stay inside COMMITTED's P (every point is in every convex robust invariant set containing
    0.3 * box, P among them)."""
    loop, hw = _committed_loop()
    sampled, _ = cf.floor(loop, hw, 0.3, rounds=4, directions=400)
    exact, left = cf.floor(loop, hw, 0.3, rounds=4, directions=400, exact=2, exact_directions=16)
    assert not left
    assert np.all(exact >= sampled * (1 - 1e-12))
    assert np.all(exact <= _committed_reach() * (1 + 1e-9))
