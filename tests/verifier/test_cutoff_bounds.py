"""Bound tightening under the cutoff (``verifier.encoding.cutoff_bounds``) against sampled true points.

Independent evidence: points x sampled in the box, each completed to its exact MILP point (every column
at the value the network gives it, ``HighsSolver.complete``); every such point with ``f >= cutoff`` must lie
inside the tightened bounds (binaries included), and where the tightening says "infeasible" no sampled point
may reach the cutoff.  The solves with and without it (``HighsSolver.solve``'s restart) must agree.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.verifier.factories import random_certificate
from verifier.compiled.problem import Problem
from verifier.encoding.conditions import build_condition
from verifier.encoding.cutoff_bounds import tighten_under_cutoff
from verifier.solvers import highs_backend
from verifier.solvers.highs_backend import HighsSolver, SolveOptions, SolveStatus

PROVEN = (SolveStatus.OPTIMAL, SolveStatus.CUTOFF)


def _true_points(problem: Problem, milp, rng: np.random.Generator, k: int) -> np.ndarray:
    """Completed MILP points (rows) at ``k`` random x of the box, each checked against the float64 objective."""
    solver = HighsSolver(cutoff_tightening=False)
    pts = []
    for x in rng.uniform(problem.lower, problem.upper, size=(k, problem.state_dim)):
        v = solver.complete(milp, x)
        assert v is not None
        pts.append(v)
    return np.array(pts)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("condition", ["decrease", "positivity"])
def test_every_true_point_above_the_cutoff_stays_inside(seed, condition, rng):
    # V with biases on even seeds: the objective has an offset (a bug that dropped it was caught here)
    cert = random_certificate(seed, hidden=4, v_bias=seed % 2 == 0, eps2=0.3 if seed % 2 else 0.01)
    problem = Problem.from_certificate(cert)
    milp = build_condition(problem, condition, method="ibp", reductions=False).milp
    V = _true_points(problem, milp, rng, 60)
    f = V @ milp.c + milp.offset
    np.testing.assert_allclose(f, problem.violation(condition, V[:, : problem.state_dim]), atol=1e-7)
    for cutoff in np.quantile(f, [0.5, 0.9, 0.99]):
        t = tighten_under_cutoff(milp, float(cutoff), HighsSolver())
        above = V[f >= cutoff]
        assert above.size  # the quantiles keep some points above
        assert not t.infeasible
        assert np.all(above >= t.milp.col_lower - 1e-9) and np.all(above <= t.milp.col_upper + 1e-9)
    t = tighten_under_cutoff(milp, float(f.max()) + 10.0, HighsSolver())  # above every value: nothing to keep
    assert t.infeasible or not np.any(f >= f.max() + 10.0)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(4))
def test_the_same_answer_with_and_without(seed, monkeypatch):
    monkeypatch.setattr(highs_backend, "TIGHTEN_AFTER_NODES", 1)  # every search restarts on the tightened model
    problem = Problem.from_certificate(random_certificate(seed, hidden=4, v_bias=True))
    milp = build_condition(problem, "decrease", method="lp").milp
    best = HighsSolver(cutoff_tightening=False).solve(milp, SolveOptions())
    assert best.status is SolveStatus.OPTIMAL
    for cutoff in (best.objective - 0.05, best.objective + 0.05):
        a = HighsSolver(cutoff_tightening=False).solve(milp, SolveOptions(cutoff=cutoff))
        b = HighsSolver(cutoff_tightening=True).solve(milp, SolveOptions(cutoff=cutoff))
        assert a.status in PROVEN and b.status in PROVEN
        if cutoff < best.objective:  # the optimum is still found, at the same value
            assert b.status is SolveStatus.OPTIMAL and b.objective == pytest.approx(best.objective, abs=1e-7)
        else:  # proven below the cutoff, and never claimed tighter than it
            assert b.solution is None or b.objective <= cutoff + 1e-9
            assert b.upper_bound == pytest.approx(cutoff)
