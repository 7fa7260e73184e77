"""Controllers of one scalar (``verifier.encoding.univariate``) and the clamp pieces (``splitting.clamp_plan``),
against the network's own forward pass, dense samples and the whole-box verdicts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.verifier.factories import random_certificate
from verifier.compiled.problem import Problem
from verifier.encoding.conditions import build_condition, controller_outputs
from verifier.encoding.milp import MilpBuilder
from verifier.encoding.network import Encoder
from verifier.encoding.splitting import clamp_plan, homogeneous_scale, plan_split, zeta_range
from verifier.encoding.univariate import unclamped_range, univariate_form
from verifier.model.certificate import Certificate
from verifier.model.certificate_io import load_certificate
from verifier.options import VerifyOptions
from verifier.results import Status
from verifier.solvers.highs_backend import HighsSolver, SolveOptions, SolveStatus
from verifier.verify import verify_certificate

ROOT = Path(__file__).resolve().parents[2]


def scalar_certificate(seed: int, vehicles: int = 2, clamp: tuple[float, float] = (-0.6, 0.4), box: float = 1.0,
                       eps2: float = 0.01, hidden: int = 6) -> Certificate:
    """A platoon certificate whose bias-free controller reads ``w . x_i`` only (rank-one first layer: rows
    ``c_j w`` with some exact negatives), with a random V (bias-free) and an asymmetric clamp."""
    rng = np.random.default_rng(seed)
    base = random_certificate(seed, system={"kind": "platoon", "vehicles": vehicles, "dt": 0.1}, c_bias=False,
                              hidden=hidden, box=box, eps2=eps2)
    doc = base.model_dump(mode="json", exclude_none=True)
    w = np.array([0.5, 2.0]) * rng.uniform(0.5, 1.5, size=2)
    c = rng.choice([-2.0, -1.0, 0.5, 1.0, 3.0], size=hidden)
    c[hidden // 2:] = -c[: hidden // 2]
    W1 = rng.normal(size=(hidden, hidden)) / np.sqrt(hidden)
    W2 = rng.normal(size=(1, hidden))
    doc["controller"]["layers"] = [{"weight": (c[:, None] * w[None, :]).tolist(), "bias": None},
                                   {"weight": W1.tolist(), "bias": None}, {"weight": W2.tolist(), "bias": None}]
    doc["controller"]["output_bounds"] = {"lower": [clamp[0]], "upper": [clamp[1]]}
    return Certificate.model_validate(doc)


@pytest.mark.parametrize("seed", range(5))
def test_univariate_form_equals_the_network(seed, rng):
    p = Problem.from_certificate(scalar_certificate(seed))
    form = univariate_form(p.controller.layers, p.controller.negative_slope, p.controller.clamp)
    assert form is not None
    X = rng.uniform(-3.0, 3.0, size=(20000, 2))
    assert np.allclose(form.value(X @ form.w), p.controller(X)[:, 0], rtol=1e-12, atol=1e-12)
    minus, plus = unclamped_range(form)
    assert minus <= 0.0 <= plus
    zeta = np.linspace(minus, plus, 1001)
    r = np.where(zeta >= 0, form.rho_plus * zeta, form.rho_minus * zeta)
    assert np.all((r >= -0.6 - 1e-12) & (r <= 0.4 + 1e-12))  # unclamped inside the range, by the formula


def test_general_controllers_are_not_univariate():
    for seed in range(4):
        net = Problem.from_certificate(random_certificate(seed, c_bias=False)).controller
        assert univariate_form(net.layers, net.negative_slope, net.clamp) is None
    net = Problem.from_certificate(random_certificate(0, c_bias=True)).controller
    assert univariate_form(net.layers, net.negative_slope, net.clamp) is None


def test_perf_n5_controller_is_univariate(rng):
    p = Problem.from_certificate(load_certificate(ROOT / "checkpoints" / "perf_n5.json"))
    form = univariate_form(p.controller.layers, p.controller.negative_slope, p.controller.clamp)
    assert form is not None
    X = rng.uniform(-1.0, 1.0, size=(20000, 2))
    assert np.allclose(form.value(X @ form.w), p.controller(X)[:, 0], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_graph_encoding_is_exact_at_pinned_inputs(seed, rng):
    """The MILP's feasible u at a fixed x is the single exact value (max and min agree with the network)."""
    p = Problem.from_certificate(scalar_certificate(seed))
    lo, hi = p.lower, p.upper
    for x in rng.uniform(lo, hi, size=(6, p.state_dim)):
        vals = []
        for sign in (1.0, -1.0):
            builder = MilpBuilder()
            xv = builder.add_vars(x, x)
            u, ulo, uhi = controller_outputs(Encoder(builder, "lp"), p, xv, lo, hi)
            r = HighsSolver().solve(builder.build(u.rows(np.array([1])).scale(sign)), SolveOptions())
            assert r.status is SolveStatus.OPTIMAL
            vals.append(sign * r.objective)
            assert np.all(ulo <= p.controller(x[2:4])[0] + 1e-12) and np.all(uhi >= p.controller(x[2:4])[0] - 1e-12)
        exact = p.controller(x[2:4])[0, 0]
        assert vals[0] == pytest.approx(exact, abs=1e-7) and vals[1] == pytest.approx(exact, abs=1e-7)


@pytest.mark.parametrize("seed", range(3))
def test_condition_value_at_a_pinned_point_matches_the_forward_pass(seed, rng):
    p = Problem.from_certificate(scalar_certificate(seed))
    for x in rng.uniform(p.lower, p.upper, size=(4, p.state_dim)):
        built = build_condition(p, "decrease", x, x)
        r = HighsSolver().solve(built.milp, SolveOptions())
        assert r.objective == pytest.approx(p.violation("decrease", x)[0], abs=1e-7)


def _in_piece(X: np.ndarray, p: Problem, w: np.ndarray, box: tuple[np.ndarray, np.ndarray], zeta: np.ndarray,
              slack: float = 1e-9) -> np.ndarray:
    lo, hi = box
    ok = np.all((lo - slack <= X) & (hi + slack >= X), axis=1)
    for j, idx in enumerate(p.inputs):
        z = X[:, idx] @ w
        ok &= (z >= zeta[j, 0] - slack) & (z <= zeta[j, 1] + slack)
    return ok


@pytest.mark.parametrize("seed", range(3))
def test_clamp_pieces_cover_the_region(seed, rng):
    """Every sampled point is in a saturated piece, or in P (every copy unclamped), and then the point where
    its ray from 0 leaves P (computed here from the constraints) lies in a piece."""
    p = Problem.from_certificate(scalar_certificate(seed, vehicles=3))
    plan = clamp_plan(p, 0.5)
    assert plan is not None and plan.kind == "clamp" and plan.zeta is not None
    form = univariate_form(p.controller.layers, p.controller.negative_slope, p.controller.clamp)
    minus, plus = unclamped_range(form)
    X = rng.uniform(p.lower, p.upper, size=(20000, p.state_dim))
    X[:2000] *= rng.uniform(0.0, 0.3, size=(2000, 1))  # points near 0 too
    Z = np.stack([X[:, idx] @ form.w for idx in p.inputs], axis=1)
    in_p = np.all((minus <= Z) & (plus >= Z), axis=1)
    covered = np.zeros(len(X), bool)
    for box, zeta in zip(plan.boxes, plan.zeta, strict=True):
        covered |= _in_piece(X, p, form.w, box, zeta)
    assert np.all(covered | in_p) and (~in_p).any()
    # the exit point of P along the ray: the smallest t >= 1 where a box bound or a zeta limit is met
    with np.errstate(divide="ignore", invalid="ignore"):
        t_box = np.where(X > 0, p.upper / X, np.where(X < 0, p.lower / X, np.inf)).min(axis=1)
        t_zeta = np.where(Z > 0, plus / Z, np.where(Z < 0, minus / Z, np.inf)).min(axis=1)
    t = np.minimum(t_box, t_zeta)[in_p]
    Y = X[in_p] * t[:, None]
    exit_covered = np.zeros(len(Y), bool)
    for box, zeta in zip(plan.boxes, plan.zeta, strict=True):
        exit_covered |= _in_piece(Y, p, form.w, box, zeta, slack=1e-9 * (1 + np.abs(Y).max()))
    assert np.all(exit_covered)


def test_clamp_plan_needs_an_active_clamp_and_a_scalar_controller():
    p = Problem.from_certificate(scalar_certificate(0, clamp=(-100.0, 100.0)))
    assert clamp_plan(p, 1.0) is None  # inactive on the region: faces
    assert plan_split(p, "decrease", "lp", True).kind == "faces"
    assert clamp_plan(Problem.from_certificate(random_certificate(2, c_bias=False)), 0.5) is None
    active = Problem.from_certificate(scalar_certificate(0))
    assert plan_split(active, "decrease", "lp", True).kind == "clamp"


def test_zeta_range_is_exact(rng):
    w = np.array([1.5, -0.25, 2.0])
    lo, hi = np.array([-1.0, 0.0, -2.0]), np.array([2.0, 3.0, 0.5])
    zlo, zhi = zeta_range(w, lo, hi)
    X = rng.uniform(lo, hi, size=(20000, 3))
    corners = np.array(np.meshgrid(*zip(lo, hi, strict=True))).reshape(3, -1).T
    assert zlo == pytest.approx((corners @ w).min()) and zhi == pytest.approx((corners @ w).max())
    assert np.all(X @ w >= zlo) and np.all(X @ w <= zhi)


# one case: (0, 0.01) and (2, 0.3) (20 s and 18 s in CI's suite) were, like (4, 0.2), violated in both plans
# (the same path); the pieces' coverage of the region is test_clamp_pieces_cover_the_region's
@pytest.mark.slow
@pytest.mark.parametrize("seed,eps2", [(4, 0.2)])
def test_clamp_pieces_and_whole_box_agree(seed, eps2):
    """Same verdict as the whole box; where violated, the same worst value (the pieces contain the worst
    point: a positive maximum on P is attained on its exit points, which the pieces contain)."""
    cert = scalar_certificate(seed, eps2=eps2)
    p = Problem.from_certificate(cert)
    assert 0.0 < homogeneous_scale(p, "lp") < 1.0
    opts = dict(conditions=("decrease",), mode="worst", attack_time_s=0.0)
    a = verify_certificate(cert, VerifyOptions.of(split="faces", **opts)).conditions["decrease"]
    b = verify_certificate(cert, VerifyOptions.of(split="none", **opts)).conditions["decrease"]
    assert "clamp" in a.message
    assert a.status is b.status
    if a.status is Status.VIOLATED:
        assert a.max_violation == pytest.approx(b.max_violation, abs=1e-6)
        assert p.violation("decrease", np.array(a.counterexample))[0] == pytest.approx(a.max_violation)
    prove = verify_certificate(cert, VerifyOptions.of(conditions=("decrease",), attack_time_s=0.0))
    assert prove.conditions["decrease"].status is b.status


@pytest.mark.slow
def test_controller_network_and_graph_agree_on_perf_n5_sub_box():
    """The network encoding and the graph encoding give the same decrease maximum on a small sub-box."""
    p = Problem.from_certificate(load_certificate(ROOT / "checkpoints" / "perf_n5.json"))
    lo, hi = -0.3 * p.upper, 0.8 * p.upper  # the clamp is active on part of it
    lo[4:], hi[4:] = 0.1, 0.1  # vehicles 1 and 2 free (three free took 29 s in CI's suite)
    a = build_condition(p, "decrease", lo, hi)
    b = build_condition(p, "decrease", lo, hi, reductions=False)
    ra, rb = HighsSolver().solve(a.milp, SolveOptions()), HighsSolver().solve(b.milp, SolveOptions())
    assert a.milp.num_binaries < b.milp.num_binaries
    assert ra.objective == pytest.approx(rb.objective, abs=1e-7)
