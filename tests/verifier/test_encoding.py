"""Each encoding against the exact function on dense samples; every bound contains sampled values."""

from __future__ import annotations

import numpy as np
import pytest

from tests.verifier.factories import LINEAR_2D, random_certificate
from verifier.compiled.problem import CompiledNetwork, Problem
from verifier.encoding.bounds import ibp_network, mirror_groups, paired_interval
from verifier.encoding.conditions import build_condition, controller_outputs
from verifier.encoding.milp import Expr, MilpBuilder
from verifier.encoding.network import Encoder, monotone_neurons
from verifier.encoding.operators import EncodingStats, L1Norm, LeakyReLU, interval_affine
from verifier.model.known_cases import platoon_case
from verifier.solvers.highs_backend import HighsSolver, SolveOptions, SolveStatus

METHODS = ("ibp", "symbolic", "lp")


def _solve_value(builder: MilpBuilder, out: Expr, sign: float) -> float:
    r = HighsSolver().solve(builder.build(out.scale(sign)), SolveOptions())
    assert r.status is SolveStatus.OPTIMAL
    return sign * r.objective


def _pin(x: np.ndarray):
    """Encode with the input fixed at x (column bounds lo = hi = x)."""
    builder = MilpBuilder()
    xv = builder.add_vars(x, x)
    return builder, xv


@pytest.mark.parametrize("method", METHODS)
def test_network_encoding_is_exact_at_sampled_points(method, rng):
    cert = random_certificate(3, hidden=6)
    net = cert.lyapunov
    box_lo, box_hi = cert.region.arrays()
    for x in rng.uniform(box_lo, box_hi, size=(8, 2)):
        builder, xv = _pin(x)
        enc = Encoder(builder, method)
        out, _ = enc.network(net.arrays(), net.activation.slope, xv, box_lo, box_hi, "V")
        exact = CompiledNetwork.from_model(net).raw(x)[0, 0]
        # the encoding's feasible output set at a fixed input is the single exact value
        assert _solve_value(builder, out, 1.0) == pytest.approx(exact, abs=1e-7)
        assert _solve_value(builder, out, -1.0) == pytest.approx(exact, abs=1e-7)


@pytest.mark.parametrize("clamp", [0.05, 0.5, 100.0])
def test_clamped_controller_encoding_is_exact(clamp, rng):
    cert = random_certificate(5, clamp=clamp)
    lo, hi = cert.region.arrays()
    for x in rng.uniform(lo, hi, size=(8, 2)):
        builder, xv = _pin(x)
        enc = Encoder(builder, "lp")
        u, _, _ = controller_outputs(enc, Problem.from_certificate(cert), xv, lo, hi)
        exact = CompiledNetwork.from_model(cert.controller)(x)[0, 0]
        assert _solve_value(builder, u, 1.0) == pytest.approx(exact, abs=1e-7)
        assert _solve_value(builder, u, -1.0) == pytest.approx(exact, abs=1e-7)


def test_l1_encoding_is_exact(rng):
    lo, hi = np.array([-1.0, -2.0, 0.0, -3.0]), np.array([2.0, 0.0, 1.0, 3.0])
    for x in rng.uniform(lo, hi, size=(10, 4)):
        builder, xv = _pin(x)
        t = L1Norm.encode(builder, xv, lo, hi, EncodingStats())
        assert _solve_value(builder, t, 1.0) == pytest.approx(np.abs(x).sum(), abs=1e-7)
        assert _solve_value(builder, t, -1.0) == pytest.approx(np.abs(x).sum(), abs=1e-7)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("condition", ["positivity", "decrease"])
def test_condition_milp_value_matches_forward_pass(method, condition, rng):
    cert = random_certificate(11, system=LINEAR_2D)
    for x in rng.uniform(-1.0, 1.0, size=(4, 2)):
        p = build_condition(Problem.from_certificate(cert), condition, x, x, method)
        r = HighsSolver().solve(p.milp, SolveOptions())
        assert r.objective == pytest.approx(Problem.from_certificate(cert).violation(condition, x)[0], abs=1e-7)


@pytest.mark.parametrize("method", METHODS)
def test_pre_activation_bounds_contain_sampled_values(method, rng):
    cert = random_certificate(7, system={"kind": "platoon", "vehicles": 2, "dt": 0.1}, hidden=6)
    lo, hi = cert.region.arrays()
    p = build_condition(Problem.from_certificate(cert), "decrease", lo, hi, method)
    X = rng.uniform(lo, hi, size=(20000, 4))
    # recompute every pre-activation of the named networks on the samples

    def pre_activations(net, inputs):
        out, Y = [], inputs
        layers = net.arrays()
        for W, b in layers:
            Z = Y @ W.T + b
            out.append(Z)
            Y = np.maximum(Z, net.activation.slope * Z)
        return out

    samples = {
        "lyapunov(x)": pre_activations(cert.lyapunov, X),
        "lyapunov(f(x))": pre_activations(cert.lyapunov, Problem.from_certificate(cert).f(X)),
        "controller[0]": pre_activations(cert.controller, X[:, :2]),
        "controller[1]": pre_activations(cert.controller, X[:, 2:]),
    }
    checked = 0
    for name, blo, bhi in p.stats.layer_bounds:
        net, k = name.split(".layers[")
        Z = samples[net][int(k[:-1])]
        assert np.all(blo - 1e-9 <= Z) and np.all(bhi + 1e-9 >= Z), name
        checked += 1
    assert checked == 12


def test_tighter_methods_are_no_looser_than_ibp():
    cert = random_certificate(7, system={"kind": "platoon", "vehicles": 2, "dt": 0.1}, hidden=6)
    widths = {}
    for method in METHODS:
        p = build_condition(Problem.from_certificate(cert), "decrease", method=method)
        widths[method] = [float((hi - lo).sum()) for _, lo, hi in p.stats.layer_bounds]
        widths[method + "_bin"] = p.milp.num_binaries
    for a, b in (("ibp", "symbolic"), ("symbolic", "lp")):
        assert all(wb <= wa + 1e-9 for wa, wb in zip(widths[a], widths[b], strict=True))
        assert widths[b + "_bin"] <= widths[a + "_bin"]
    assert sum(widths["lp"]) < 0.9 * sum(widths["ibp"])


def test_ibp_matches_interval_arithmetic_by_hand():
    layers = [(np.array([[1.0, -2.0]]), np.array([0.5])), (np.array([[3.0]]), np.array([0.0]))]
    (l1, u1), (l2, u2) = ibp_network(layers, 0.1, np.array([-1.0, -1.0]), np.array([1.0, 1.0]))
    assert (l1[0], u1[0]) == (-2.5, 3.5)
    assert (l2[0], u2[0]) == pytest.approx((3 * -0.25, 3 * 3.5))


def test_mirrored_and_duplicated_neurons_share_one_binary(rng):
    """sigma(w x), sigma(-w x), sigma(2 w x): one phase binary, and the encoding stays exact."""
    w = np.array([[0.7, -1.3]])
    W1 = np.vstack([w, -w, 2 * w, np.array([[1.0, 1.0]])])
    layers = [(W1, np.zeros(4)), (np.array([[1.0, 2.0, -0.5, 1.5]]), np.zeros(1))]
    lo, hi = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    for x in rng.uniform(lo, hi, size=(10, 2)):
        builder, xv = _pin(x)
        enc = Encoder(builder, "ibp")
        out, _ = enc.network(layers, 0.1, xv, lo, hi, "net")
        milp = builder.build(out)
        assert milp.num_binaries == 2 and enc.stats.shared_binaries == 2
        Y = W1 @ x
        exact = layers[1][0] @ np.maximum(Y, 0.1 * Y)
        assert _solve_value(builder, out, 1.0) == pytest.approx(exact[0], abs=1e-7)
        assert _solve_value(builder, out, -1.0) == pytest.approx(exact[0], abs=1e-7)


def test_paired_interval_contains_samples_and_is_no_looser_than_ibp(rng):
    """Mirrored pre-activations (exact negatives) are bounded jointly: sampled values inside, never looser
    than IBP, and ``sigma(z) + sigma(-z) >= 0`` exactly (IBP's lower bound is negative)."""
    a = 0.1
    W0 = rng.normal(size=(3, 4))
    W0 = np.vstack([W0, -W0, rng.normal(size=(1, 4))])  # rows 3..5 mirror 0..2, row 6 alone
    builder = MilpBuilder()
    lo, hi = -np.ones(4), 2.0 * np.ones(4)
    x = builder.add_vars(lo, hi)
    z = x.affine(W0)
    zlo, zhi = interval_affine(W0, np.zeros(7), lo, hi)
    W1 = rng.normal(size=(5, 7))
    W1[0] = [1.0, 0, 0, 1.0, 0, 0, 0]  # sigma(z_0) + sigma(-z_0)
    b1 = rng.normal(size=5)
    b1[0] = 0.0
    plo, phi = paired_interval(W1, b1, z, zlo, zhi, a)
    act = LeakyReLU(a)
    ilo, ihi = interval_affine(W1, b1, *act.interval(zlo, zhi))
    assert np.all(plo >= ilo - 1e-12) and np.all(phi <= ihi + 1e-12)
    assert plo[0] == 0.0 and ilo[0] < 0.0
    X = rng.uniform(lo, hi, size=(20000, 4))
    Z1 = act.forward(X @ W0.T) @ W1.T + b1
    assert np.all(plo - 1e-12 <= Z1) and np.all(phi + 1e-12 >= Z1)
    # exact for a single pair: (1 - a) |z_0| over z_0's range, attained at a corner of the box
    assert phi[0] == pytest.approx((1.0 - a) * max(-zlo[0], zhi[0]), rel=1e-10)  # pad 1e-12


def test_mirror_groups_pair_exact_negatives_only():
    builder = MilpBuilder()
    x = builder.add_vars(-np.ones(2), np.ones(2))
    W = np.array([[1.0, 2.0], [-1.0, -2.0], [1.0, 2.0], [2.0, 4.0], [-1.0, -2.0000001]])
    owner, sign = mirror_groups(x.affine(W))
    assert owner.tolist() == [0, 0, 0, 3, 4] and sign.tolist() == [1.0, -1.0, 1.0, 1.0, 1.0]


def test_l1_lyapunov_needs_no_binary_in_a_max_of_minus_v(rng):
    """``-V(x)`` with V = ||T x||_1 (two layers, positive weights after the first): every hidden neuron is
    relaxed (``monotone_neurons``), and the maximum at pinned inputs is still exactly ``-V(x)``."""
    case = platoon_case(2, True)
    p = Problem.from_certificate(case.certificate)
    V = p.lyapunov
    flags = monotone_neurons(V.layers, -1.0)
    assert all(f.all() for f in flags)
    assert not monotone_neurons(V.layers, 1.0)[0].any()
    for x in rng.uniform(p.lower, p.upper, size=(5, p.state_dim)):
        builder = MilpBuilder()
        xv = builder.add_vars(x, x)
        enc = Encoder(builder, "lp")
        out, _ = enc.network(V.layers, V.negative_slope, xv, p.lower, p.upper, "V", -1.0)
        milp = builder.build(out.scale(-1.0))
        assert milp.num_binaries == 0
        r = HighsSolver().solve(milp, SolveOptions())
        assert -r.objective == pytest.approx(V.raw(x)[0, 0], abs=1e-9)
    built = build_condition(p, "positivity")
    assert built.milp.num_binaries <= p.state_dim  # only the l1 norm's open signs
