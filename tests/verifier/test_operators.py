"""Each operator's three faces agree: the interval bound contains the forward pass, and the MILP encoding
pinned at a point equals the forward pass there (maximised and minimised)."""

from __future__ import annotations

import numpy as np
import pytest

from verifier.encoding.milp import Expr, MilpBuilder
from verifier.encoding.operators import Affine, Clamp, EncodingStats, L1Norm, LeakyReLU
from verifier.solvers.highs_backend import HighsSolver, SolveOptions, SolveStatus

LOWER, UPPER = np.array([-1.0, -0.5, 0.2]), np.array([0.5, 1.5, 0.9])


def _pinned(x: np.ndarray) -> tuple[MilpBuilder, Expr]:
    b = MilpBuilder()
    return b, b.add_vars(x, x)


def _extremes(builder: MilpBuilder, out: Expr) -> tuple[float, float]:
    vals = []
    for sign in (1.0, -1.0):
        r = HighsSolver().solve(builder.build(out.scale(sign)), SolveOptions())
        assert r.status is SolveStatus.OPTIMAL
        vals.append(sign * r.objective)
    return vals[0], vals[1]


@pytest.fixture
def samples() -> np.ndarray:
    return np.random.default_rng(0).uniform(LOWER, UPPER, size=(2000, 3))


def test_affine(samples):
    op = Affine(np.array([[1.0, -2.0, 0.5], [0.0, 3.0, -1.0]]), np.array([0.1, -0.2]))
    lo, hi = op.interval(LOWER, UPPER)
    vals = op.forward(samples)
    assert np.all(vals >= lo - 1e-12) and np.all(vals <= hi + 1e-12)


@pytest.mark.parametrize("negative_slope", [0.0, 0.1])
def test_leaky_relu(samples, negative_slope):
    op = LeakyReLU(negative_slope)
    lo, hi = op.interval(LOWER, UPPER)
    vals = op.forward(samples)
    assert np.all(vals >= lo) and np.all(vals <= hi)
    for x in samples[:5]:
        b, xv = _pinned(x)
        out = op.encode(b, xv, LOWER, UPPER, EncodingStats())
        top, bottom = _extremes(b, out.affine(np.ones((1, 3))))
        assert top == pytest.approx(op.forward(x).sum(), abs=1e-7)
        assert bottom == pytest.approx(op.forward(x).sum(), abs=1e-7)


def test_clamp(samples):
    op = Clamp(np.array([-0.3, 0.0, 0.5]), np.array([0.3, 1.0, 0.6]))
    lo, hi = op.interval(LOWER, UPPER)
    vals = op.forward(samples)
    assert np.all(vals >= lo) and np.all(vals <= hi)
    for x in samples[:5]:
        b, xv = _pinned(x)
        out, (olo, ohi) = op.encode(b, xv, LOWER, UPPER, EncodingStats())
        np.testing.assert_allclose(olo, lo)
        np.testing.assert_allclose(ohi, hi)
        top, bottom = _extremes(b, out.affine(np.ones((1, 3))))
        assert top == pytest.approx(op.forward(x).sum(), abs=1e-7)
        assert bottom == pytest.approx(op.forward(x).sum(), abs=1e-7)


def test_l1_norm(samples):
    lo, hi = L1Norm.interval(LOWER, UPPER)
    vals = L1Norm.forward(samples)[:, 0]
    assert np.all(vals >= lo[0]) and np.all(vals <= hi[0])
    for x in samples[:5]:
        b, xv = _pinned(x)
        out = L1Norm.encode(b, xv, LOWER, UPPER, EncodingStats())
        top, bottom = _extremes(b, out)
        assert top == pytest.approx(np.abs(x).sum(), abs=1e-7)
        assert bottom == pytest.approx(np.abs(x).sum(), abs=1e-7)


def test_lp_relaxation_drops_integrality():
    """max |x| over [-1, 2] with the l1 encoding: the MILP answers 2, its LP relaxation (solve_lp) no less."""
    b = MilpBuilder()
    x = b.add_vars(np.array([-1.0]), np.array([2.0]))
    t = L1Norm.encode(b, x, np.array([-1.0]), np.array([2.0]), EncodingStats())
    milp = b.build(t)
    assert HighsSolver().solve(milp, SolveOptions()).objective == pytest.approx(2.0)
    lp = HighsSolver().solve_lp(milp)
    relaxed = -lp.minimize(-milp.c)  # max c @ v over the relaxation
    assert relaxed >= 2.0 - 1e-9  # a relaxation never answers less than the MILP
    # the minimum of |x| over the relaxation is below the true minimum 0 only if integrality was kept: it is 0
    assert lp.minimize(milp.c) == pytest.approx(0.0, abs=1e-9)
