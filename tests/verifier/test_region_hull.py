"""The linear regions and graph facets of small controllers (``verifier.encoding.region_hull``) against the float64
forward pass on random points of the box: every region's formula is exact where it holds, the regions cover
the box, and every generated facet holds at every sampled point of the graph (with the clamp active too)."""

from __future__ import annotations

import numpy as np
import pytest

import verifier.encoding.conditions as conditions
from tests.verifier.factories import random_certificate
from verifier.compiled.problem import CompiledNetwork, Problem
from verifier.encoding.conditions import build_condition
from verifier.encoding.region_hull import IllConditionedError, _vertices, graph_facets, regions
from verifier.solvers.highs_backend import HighsSolver, SolveOptions


def _controller(seed: int, clamp: float, hidden: int = 3) -> CompiledNetwork:
    return CompiledNetwork.from_model(random_certificate(seed, hidden=hidden, clamp=clamp).controller)


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("clamp", [0.2, 100.0])
def test_regions_cover_the_box_exactly(seed, clamp, rng):
    net = _controller(seed, clamp)
    lo, hi = np.array([-1.0, -0.5]), np.array([0.5, 1.0])
    regs = regions(net.layers, net.negative_slope, net.clamp, lo, hi)
    assert regs is not None and len(regs) >= 1
    X = rng.uniform(lo, hi, size=(2000, 2))
    exact = net(X)
    covered = np.zeros(len(X), bool)
    for reg in regs:
        inside = np.all(reg.h + 1e-12 >= X @ reg.H.T, axis=1) if reg.H.size else np.ones(len(X), bool)
        np.testing.assert_allclose(X[inside] @ reg.G.T + reg.g, exact[inside], atol=1e-9)
        covered |= inside
    assert covered.all()


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("clamp", [0.2, 100.0])
def test_every_facet_holds_on_the_graph(seed, clamp, rng):
    net = _controller(seed, clamp)
    lo, hi = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    regs = regions(net.layers, net.negative_slope, net.clamp, lo, hi)
    facets = graph_facets(regs, lo, hi)
    assert facets is not None
    F, c = facets
    grid = np.array(np.meshgrid(*[np.linspace(-1.0, 1.0, 41)] * 2)).reshape(2, -1).T
    X = np.vstack([rng.uniform(lo, hi, size=(5000, 2)), grid])
    G = np.hstack([X, net(X)])
    assert np.all(c + 1e-12 >= G @ F.T)
    # and they cut: the hull is tighter than the box of (x, u) somewhere (some facet involves u)
    assert np.abs(F[:, 2:]).max() > 0.0


def test_facets_on_a_face_leave_the_fixed_coordinate_out(rng):
    net = _controller(3, 0.3)
    lo, hi = np.array([0.7, -1.0]), np.array([0.7, 1.0])  # x_0 fixed: a face
    F, c = graph_facets(regions(net.layers, net.negative_slope, net.clamp, lo, hi), lo, hi)
    X = np.column_stack([np.full(3000, 0.7), rng.uniform(-1.0, 1.0, 3000)])
    assert np.all(np.hstack([X, net(X)]) @ F.T <= c + 1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(3))
def test_the_decrease_milp_is_unchanged_at_every_point_and_in_its_optimum(seed, rng, monkeypatch):
    """The facets only cut the relaxation: the completed MILP point at any x has the true objective, and the
    MILP's optimum is the same with and without them (the paper's formulation has none)."""
    monkeypatch.setattr(conditions, "HULL_MIN_BINARIES", 0)  # every box keeps its rows
    problem = Problem.from_certificate(random_certificate(seed, hidden=3, clamp=0.3))
    with_facets = build_condition(problem, "decrease")
    assert with_facets.stats.graph_facets > 0
    for x in rng.uniform(problem.lower, problem.upper, size=(20, problem.state_dim)):
        v = HighsSolver().complete(with_facets.milp, x)
        assert v is not None
        assert v @ with_facets.milp.c + with_facets.milp.offset == pytest.approx(
            problem.violation("decrease", x)[0], abs=1e-7)
    a = HighsSolver().solve(with_facets.milp, SolveOptions())
    b = HighsSolver().solve(build_condition(problem, "decrease", reductions=False).milp, SolveOptions())
    assert a.objective == pytest.approx(b.objective, abs=1e-7)


@pytest.mark.parametrize("seed", range(2))
def test_a_small_whole_box_drops_the_rows_and_stays_exact_a_face_keeps_them(seed, rng, monkeypatch):
    """``wants_hull_rows``: a whole box with fewer than ``HULL_MIN_BINARIES`` binaries keeps only the facet rows
    that its root LP optimum without them violates (its V(f(x)) bounds were computed with all of them: still
    sound), and the completed MILP point at any x still has the true objective; a face keeps all its rows."""
    problem = Problem.from_certificate(random_certificate(seed, hidden=3, clamp=0.3))
    monkeypatch.setattr(conditions, "HULL_MIN_BINARIES", 0)
    kept = build_condition(problem, "decrease")
    monkeypatch.setattr(conditions, "HULL_MIN_BINARIES", kept.milp.num_binaries + 1)
    whole = build_condition(problem, "decrease")
    assert kept.stats.graph_facets > whole.stats.graph_facets
    assert whole.milp.num_rows == kept.milp.num_rows - kept.stats.graph_facets + whole.stats.graph_facets
    def root(milp):
        return -HighsSolver().solve_lp(milp).minimize(-milp.c)

    assert root(whole.milp) >= root(kept.milp) - 1e-9  # fewer rows: never a tighter relaxation
    for x in rng.uniform(problem.lower, problem.upper, size=(10, problem.state_dim)):
        v = HighsSolver().complete(whole.milp, x)
        assert v is not None
        assert v @ whole.milp.c + whole.milp.offset == pytest.approx(problem.violation("decrease", x)[0], abs=1e-7)
    lo, hi = problem.lower.copy(), problem.upper.copy()
    lo[0] = hi[0]
    assert build_condition(problem, "decrease", lo, hi).stats.graph_facets > 0


def test_a_vertex_at_a_tiny_angle_gives_no_facets():
    """Two rows meeting inside the box at a sine of 1e-8: the vertex cannot be placed to the pad, so the
    region refuses (and ``facets_of`` then adds nothing) instead of risking a facet that cuts the graph."""
    lo, hi = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    H = np.array([[0.0, 1.0], [1e-8, -1.0]])  # x_1 <= 0 and x_1 >= 1e-8 x_0: a thin wedge at the origin
    with pytest.raises(IllConditionedError):
        _vertices(H, np.zeros(2), lo, hi)
    H = np.array([[0.0, 1.0], [0.0, -1.0]])  # exactly parallel: a segment, no tiny angle
    assert _vertices(H, np.zeros(2), lo, hi).shape == (2, 2)
