"""The string-stability ceiling q* and the start allowance (``verifier.claims.string_ceiling``) against closed forms,
brute-force sums and sampling."""

from __future__ import annotations

from itertools import product

import numpy as np
import pytest

from verifier.claims.string_ceiling import (
    ceiling_figures,
    impulse_sum,
    is_convex,
    linear_gain,
    loop_matrices,
    markov_parameters,
    max_on_box,
    q_star,
    rate,
    start_allowances,
)
from verifier.compiled.problem import CompiledNetwork
from verifier.compiled.separable_problem import SeparableProblem
from verifier.model.certificate import Certificate, Network
from verifier.model.known_cases import l1_lyapunov_layers

DT = 0.1
GAINS = [(1.2, 8.0), (0.7, 8.9), (0.04, 2.4), (1.0, 2.0)]


def _brute(k: tuple[float, float], eps2: float, terms: int = 100_000) -> float:
    """``1 / (mu sum_k mu^k |t_k|)`` by a long direct sum (``mu^k t_k = K (mu F)^k B``)."""
    mu = rate(eps2)
    K = np.asarray(k)
    _, B, F = loop_matrices(K, DT)
    G, x, total = mu * F, B.copy(), 0.0
    for _ in range(terms):
        total += abs(float(K @ x))
        x = G @ x
    return 1.0 / (mu * total)


@pytest.mark.parametrize(("k", "eps2"), [(k, e) for k in GAINS for e in (0.0, 0.001, 0.005)
                                         if not (k == (0.04, 2.4) and e == 0.005)])
@pytest.mark.slow
def test_q_star_matches_the_brute_force_sum(k, eps2):
    assert q_star(k, DT, eps2) == pytest.approx(_brute(k, eps2), rel=1e-11)


def test_q_star_measured_values_of_the_issue():
    assert q_star((1.2, 8.0), DT, 0.005) == pytest.approx(0.9504, abs=1e-4)
    assert q_star((0.7, 8.9), DT, 0.002) == pytest.approx(0.9778, abs=1e-4)


@pytest.mark.parametrize("k", GAINS)
@pytest.mark.parametrize("eps2", [0.0, 0.001])
def test_q_star_closed_form_with_one_sign_change(k, eps2):
    """With two positive real modes, ``t_k = a l_1^k + b l_2^k`` changes sign once, at k0 (t_k >= 0 before,
    < 0 after), so ``sum mu^k |t_k| = 2 S(k0) - S(inf)`` with the geometric sums ``S(n) = sum_{k<n} mu^k t_k
    = K (I - (mu F)^n) (I - mu F)^-1 B``."""
    K = np.asarray(k)
    _, B, F = loop_matrices(K, DT)
    assert np.all(np.linalg.eigvals(F).real > 0) and np.all(np.isreal(np.linalg.eigvals(F)))
    t = markov_parameters(k, DT, 5000)
    k0 = int(np.argmax(t < 0.0))
    assert k0 > 0 and np.all(t[:k0] >= 0.0) and np.all(t[k0:] < 0.0)
    mu = rate(eps2)
    G = mu * F
    inv = np.linalg.solve(np.eye(2) - G, B)
    total = 2.0 * float(K @ (inv - np.linalg.matrix_power(G, k0) @ inv)) - float(K @ inv)
    assert q_star(k, DT, eps2) == pytest.approx(1.0 / (mu * total), rel=1e-11)
    if eps2 == 0.0:  # the DC gain K (I - F)^-1 B is 1
        assert float(K @ inv) == pytest.approx(1.0, rel=1e-12)


def test_overshoot_puts_the_ceiling_below_one_even_at_eps2_zero():
    """sum |t_k| >= |sum t_k| = 1, with equality iff no t_k < 0: (1.2, 8) overshoots."""
    assert np.any(markov_parameters((1.2, 8.0), DT, 100) < 0.0)
    assert q_star((1.2, 8.0), DT, 0.0) < 0.97


def test_the_sum_diverges_when_the_loop_is_slower_than_the_rate():
    """(0.04, 2.4) has the slow mode 0.9983: at eps2 = 0.005 no positive decay exists."""
    assert not impulse_sum((0.04, 2.4), DT, 0.005).converges
    assert q_star((0.04, 2.4), DT, 0.005) == 0.0


def test_impulse_sum_remainder_encloses_the_long_sum():
    s = impulse_sum((1.2, 8.0), DT, 0.005)
    long = 1.0 / (rate(0.005) * _brute((1.2, 8.0), 0.005))
    assert s.partial - 1e-12 <= long <= s.partial + s.tail_bound + 1e-12


def _l1_net(T: np.ndarray, slope: float = 0.0) -> CompiledNetwork:
    net = Network.model_validate({"activation": {"kind": "leaky_relu", "negative_slope": slope},
                                  "layers": l1_lyapunov_layers(T, slope)})
    return CompiledNetwork.from_model(net)


def test_max_on_box_of_a_convex_w_is_its_vertex_maximum_and_bounds_samples():
    rng = np.random.default_rng(0)
    T = rng.normal(size=(5, 2))
    net = _l1_net(T, 0.1)
    assert is_convex(net)
    d = np.array([0.7, 2.0])
    m = max_on_box(net, d)
    Z = rng.uniform(-d, d, size=(20_000, 2))
    vertices = np.array(list(product(*[(-w, w) for w in d])))
    exact = float(np.abs(vertices @ T.T).sum(axis=1).max())
    assert exact <= m <= exact * (1 + 1e-10)
    assert np.abs(Z @ T.T).sum(axis=1).max() <= m


def test_a_non_convex_w_gets_a_sound_interval_bound():
    layers = [{"weight": [[1.0, 0.0], [0.0, 1.0]], "bias": None}, {"weight": [[1.0, -0.5]], "bias": None}]
    net = CompiledNetwork.from_model(Network.model_validate({"activation": {"kind": "relu"}, "layers": layers}))
    assert not is_convex(net)
    d = np.array([1.0, 1.0])
    Z = np.random.default_rng(1).uniform(-d, d, size=(20_000, 2))
    sampled = float((np.maximum(Z[:, 0], 0) - 0.5 * np.maximum(Z[:, 1], 0)).max())
    assert max_on_box(net, d) >= sampled


def test_allowance_boxes_lie_in_the_level_sets_and_are_the_largest():
    rng = np.random.default_rng(2)
    T = rng.normal(size=(4, 2))
    net = _l1_net(T)
    c = np.array([1.0, 0.5, 0.2])
    d = np.array([[2.0, 5.0], [2.0, 2.0], [2.0, 2.0]])
    rho = 0.3
    allow = start_allowances(rho, c, net, d)
    for ci, di, a in zip(c, d, allow, strict=True):
        box = np.array([a.metres, a.mps])
        np.testing.assert_allclose(box, a.scale * di)
        Z = rng.uniform(-box, box, size=(20_000, 2))
        corners = np.array(list(product(*[(-w, w) for w in box])))
        assert np.all(ci * np.abs(np.vstack([Z, corners]) @ T.T).sum(axis=1) <= rho)
        if a.scale < 1.0:  # 0.1% larger leaves the level set at some corner
            assert np.any(ci * np.abs(1.001 * corners @ T.T).sum(axis=1) > rho)
    assert start_allowances(-1.0, c, net, d)[0].scale == 0.0


def _doc(controller: dict, box: float = 0.5) -> dict:
    T = np.array([[1.0, 0.2], [0.1, 2.0]])
    lay = l1_lyapunov_layers(T, 0.0)
    return {"format": "lyapcert/v1", "system": {"kind": "platoon", "vehicles": 3, "dt": DT},
            "lyapunov": {"kind": "separable", "activation": {"kind": "relu"}, "layers": lay,
                         "weights": [1.0, 0.9, 0.81], "supply": {"activation": {"kind": "relu"}, "layers": lay}},
            "controller": controller, "region": {"lower": [-box] * 6, "upper": [box] * 6}, "eps1": 1e-3,
            "eps2": 0.005}


def _sp(doc: dict) -> SeparableProblem:
    return SeparableProblem.from_certificate(Certificate.model_validate(doc))


def test_ceiling_figures_of_a_linear_controller_and_of_an_active_clamp():
    linear = {"layers": [{"weight": [[1.2, 8.0]], "bias": None}], "output_bounds": {"lower": [-5.0], "upper": [5.0]}}
    fig = ceiling_figures(_sp(_doc(linear)), rho=0.1)
    assert fig.q_star == pytest.approx(q_star((1.2, 8.0), DT, 0.005))
    assert len(fig.allowance_m) == 3 and fig.allowance_m[0] < fig.allowance_m[-1]
    clamped = ceiling_figures(_sp(_doc(linear, box=1.0)), rho=0.1)
    assert clamped.q_star is None  # |K z| reaches 9.2 > 5 on [-1, 1]^2


def test_linear_gain_reads_a_deep_linear_network():
    from verifier.model.known_cases import linear_controller_layers

    layers = linear_controller_layers(np.array([[0.7, 8.9]]), 0.1)
    doc = _doc({"activation": {"kind": "leaky_relu", "negative_slope": 0.1}, "layers": layers})
    K = linear_gain(_sp(doc).controller, np.array([0.5, 0.5]))
    np.testing.assert_allclose(K, [0.7, 8.9], rtol=1e-12)
    bent = _doc({"activation": {"kind": "relu"}, "layers": [{"weight": [[1.0, 0.0]], "bias": None},
                                                          {"weight": [[1.0]], "bias": None}]})
    assert linear_gain(_sp(bent).controller, np.array([0.5, 0.5])) is None
