"""trainer.model.soft_core_init: the soft-core law as an exact network, and perf_guide's pinned origin kinks."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from platoon.scenarios import get_scenario
from trainer.model.models import ControllerNet
from trainer.model.soft_core_init import ridge_core, ridge_core_layers, soft_core, soft_core_layers
from trainer.perf_guide import PerfTarget, main, pin_zeros, train_for_performance


def _net(k=(1.0, 10.0), dead=0.6, r=0.3) -> ControllerNet:
    pi = ControllerNet(8, 0.1, True, 5.0)
    pi.set_weights(*soft_core_layers(k, dead, r, 8, 0.1))
    return pi


@pytest.mark.parametrize(("k", "dead", "r"),
                         [((1.0, 10.0), 0.6, 0.3), ((0.6, 9.0), 0.45, 1.0), ((2.0, 3.0), 0.1, 0.05)])
def test_the_network_is_the_closed_form_law(k, dead, r):
    x = np.random.default_rng(0).uniform(-1.0, 1.0, (4000, 2)) * [2.0, 1.0]
    x = np.vstack([x, np.zeros((1, 2)), [[dead / k[0], 0.0]], [[-dead / k[0], 0.0]]])  # the kinks themselves
    z = x @ np.asarray(k)
    expected = np.clip(soft_core(z, dead, r), -5.0, 5.0)
    with torch.no_grad():
        got = _net(k, dead, r)(torch.as_tensor(x)).numpy()
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
    # by hand: the core's slope is r k, outside it the full slope, shifted by (1 - r) D towards 0
    assert soft_core(np.array([dead / 2]), dead, r)[0] == pytest.approx(r * dead / 2)
    assert soft_core(np.array([2 * dead]), dead, r)[0] == pytest.approx(2 * dead - (1 - r) * dead)


@pytest.mark.parametrize(("hidden", "dead", "r", "match"),
                         [(6, 0.5, 0.3, "8 neurons"), (8, 0.0, 0.3, "positive"), (8, 0.5, 0.0, "in \\(0, 1\\]"),
                          (8, 0.5, 1.5, "in \\(0, 1\\]")])
def test_bad_shapes_are_refused(hidden, dead, r, match):
    with pytest.raises(ValueError, match=match):
        soft_core_layers((1.0, 10.0), dead, r, hidden, 0.1)


def test_pinned_zeros_stay_zero_and_the_rest_train():
    pi = _net()
    zero = [(p.detach() == 0).clone() for p in pi.parameters()]
    before = [p.detach().clone() for p in pi.parameters()]
    assert pin_zeros(pi) == sum(int(z.sum()) for z in zero) > 0
    scen = get_scenario("paper-100").with_overrides(vehicles=10, duration=10.0)
    torch.manual_seed(0)
    train_for_performance(pi, scen, PerfTarget(jerk_budget=5.0), steps=3, lr=1e-2, episodes=1)
    after = [p.detach() for p in pi.parameters()]
    for z, p1 in zip(zero, after, strict=True):
        assert torch.all(p1[z] == 0.0)
    assert any(not torch.equal(p0[~z], p1[~z]) for z, p0, p1 in zip(zero, before, after, strict=True))
    # every kink stays on a first-layer neuron's line, two of them through the origin: pi is positively
    # homogeneous near the origin, pi(t x) = t pi(x) for small t > 0
    x = torch.tensor([[0.01, 0.002], [-0.003, 0.004], [0.02, -0.001]], dtype=torch.float64)
    with torch.no_grad():
        torch.testing.assert_close(pi(0.5 * x), 0.5 * pi(x), rtol=1e-9, atol=1e-14)


def test_init_core_without_biases_is_refused(tmp_path):
    with pytest.raises(SystemExit):
        main(["--init-core", "0.6", "0.3", "--no-bias", "--steps", "1", "--out", str(tmp_path / "o.json")])
    with pytest.raises(SystemExit):
        main(["--init-core", "0.6", "0", "--steps", "1", "--out", str(tmp_path / "o.json")])
    assert not (tmp_path / "o.json").exists()


RIDGE = dict(k=(1.2391, 8.1586), ridge=(0.30344, 0.95285), dead=0.1389, weight=3.9733)
"""checkpoints/ridge_n1.json's law (bench/ridge_search.py), rounded."""


@pytest.mark.parametrize("law", [RIDGE, dict(k=(1.0, 10.0), ridge=(1.0, 10.0), dead=0.6, weight=0.7),
                                 dict(k=(2.0, 3.0), ridge=(-0.6, 0.8), dead=0.3, weight=0.5)])
def test_the_ridge_network_is_the_closed_form_law(law):
    pi = ControllerNet(8, 0.1, True, 5.0)
    pi.set_weights(*ridge_core_layers(law["k"], law["ridge"], law["dead"], law["weight"], 8, 0.1))
    x = np.random.default_rng(1).uniform(-1.0, 1.0, (4000, 2)) * [2.0, 5.0]
    w = np.asarray(law["ridge"])
    kinks = np.outer([law["dead"], -law["dead"]], w / (w @ w))  # the two ridge kinks themselves
    x = np.vstack([x, np.zeros((1, 2)), kinks])
    expected = np.clip(ridge_core(x, law["k"], law["ridge"], law["dead"], law["weight"]), -5.0, 5.0)
    with torch.no_grad():
        got = pi(torch.as_tensor(x)).numpy()
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)


def test_the_ridge_core_by_hand():
    # inside the band the small-signal gains k - C w, outside the full gains shifted by C D towards 0
    k, w, d, c = RIDGE["k"], RIDGE["ridge"], RIDGE["dead"], RIDGE["weight"]
    small = np.asarray(k) - c * np.asarray(w)
    x = np.array([0.01, 0.02])
    assert ridge_core(x, k, w, d, c) == pytest.approx(small @ x)
    x = np.array([2.0, 0.0])  # w . x = 0.607 > D
    assert ridge_core(x, k, w, d, c) == pytest.approx(k[0] * 2.0 - c * d)
    # the soft core is the ridge core along k
    z = np.random.default_rng(2).uniform(-1, 1, (50, 2))
    np.testing.assert_allclose(ridge_core(z, (1.0, 10.0), (1.0, 10.0), 0.6, 0.7),
                               soft_core(z @ np.array([1.0, 10.0]), 0.6, 0.3), rtol=0, atol=1e-12)


@pytest.mark.parametrize(("ridge", "dead", "weight", "match"),
                         [((0.3, 0.95), 0.1, -1.0, "C must be >= 0"), ((0.3, 0.95), 0.0, 1.0, "positive"),
                          ((0.3, 0.95), 0.1, 5.0, "small-signal gains"), ((0.0, 1.0), 0.1, 9.0, "small-signal")])
def test_bad_ridges_are_refused(ridge, dead, weight, match):
    with pytest.raises(ValueError, match=match):
        ridge_core_layers((1.2, 8.0), ridge, dead, weight, 8, 0.1)


def test_init_ridge_flags(tmp_path):
    out = tmp_path / "o.json"
    for bad in (["--init-ridge", "0.3", "0.95", "0.1", "1", "--init-core", "0.6", "0.3"],
                ["--init-ridge", "0.3", "0.95", "0.1", "1", "--no-bias"],
                ["--init-ridge", "0.3", "0.95", "0.1", "5"]):  # small-signal position gain 1.2 - 1.5 < 0
        with pytest.raises(SystemExit):
            main(bad + ["--steps", "1", "--out", str(out)])
    assert not out.exists()


def test_origin_slopes_are_the_core_gains_and_catch_a_lost_core():
    from trainer.perf_guide import origin_slopes
    pi = ControllerNet(8, 0.1, True, 5.0)
    pi.set_weights(*ridge_core_layers(RIDGE["k"], RIDGE["ridge"], RIDGE["dead"], RIDGE["weight"], 8, 0.1))
    small = np.asarray(RIDGE["k"]) - RIDGE["weight"] * np.asarray(RIDGE["ridge"])
    got = origin_slopes(pi)
    assert got["+e_p"] == pytest.approx(small[0], rel=1e-6) and got["-e_p"] == pytest.approx(small[0], rel=1e-6)
    assert got["+e_v"] == pytest.approx(small[1], rel=1e-6) and got["-e_v"] == pytest.approx(small[1], rel=1e-6)
    # a heavier band (C larger than the position gain allows) leaves no position feedback at 0
    bad = ControllerNet(8, 0.1, True, 5.0)
    bad.set_weights(*ridge_core_layers(RIDGE["k"], RIDGE["ridge"], RIDGE["dead"], RIDGE["weight"], 8, 0.1))
    with torch.no_grad():
        bad.layers[-1].weight[0, 4:8] *= 1.2  # the band's output weights: C 20% larger
    assert min(origin_slopes(bad).values()) < 0.0
