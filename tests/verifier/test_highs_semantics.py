"""Pin HiGHS's cutoff/target semantics that the verifier's verdicts rely on (highspy 1.16)."""

from __future__ import annotations

import numpy as np
import pytest

from verifier.encoding.milp import Expr, MilpBuilder
from verifier.encoding.operators import EncodingStats, L1Norm
from verifier.solvers.highs_backend import HighsSolver, SolveOptions, SolveStatus


def _max_abs_problem(offset: float = 0.0):
    """max |x| - 0.3 + offset over x in [-1, 2] (optimum 1.7 + offset at x = 2), needing a binary."""
    b = MilpBuilder()
    x = b.add_vars(np.array([-1.0]), np.array([2.0]))
    t = L1Norm.encode(b, x, np.array([-1.0]), np.array([2.0]), EncodingStats())
    return b.build(t + Expr.constant(np.array([offset - 0.3])))


def test_plain_maximisation_includes_offset():
    r = HighsSolver().solve(_max_abs_problem(offset=5.0), SolveOptions())
    assert r.status is SolveStatus.OPTIMAL
    assert r.objective == pytest.approx(6.7)
    assert r.upper_bound == pytest.approx(6.7)
    assert r.solution[0] == pytest.approx(2.0)


def test_cutoff_above_optimum_proves_the_bound():
    r = HighsSolver().solve(_max_abs_problem(), SolveOptions(cutoff=1.8))
    assert r.status is SolveStatus.CUTOFF
    assert r.upper_bound == 1.8 and r.solution is None


def test_cutoff_includes_the_offset():
    # optimum 1.7 + 5: a cutoff of 6 (between 1.7 and 6.7) must not prune the optimum
    r = HighsSolver().solve(_max_abs_problem(offset=5.0), SolveOptions(cutoff=6.0))
    assert r.status is SolveStatus.OPTIMAL
    assert r.objective == pytest.approx(6.7)


def test_cutoff_below_optimum_still_finds_it():
    r = HighsSolver().solve(_max_abs_problem(), SolveOptions(cutoff=0.5))
    assert r.status is SolveStatus.OPTIMAL
    assert r.objective == pytest.approx(1.7)


def test_reported_bound_never_below_the_cutoff():
    # the optimum -0.3 lies below the cutoff 0: nodes pruned by the cutoff only prove f <= 0
    b = MilpBuilder()
    x = b.add_vars(np.array([0.0]), np.array([0.0]))
    r = HighsSolver().solve(b.build(x + Expr.constant(np.array([-0.3]))), SolveOptions(cutoff=0.0))
    assert r.upper_bound is None or r.upper_bound >= 0.0


def test_target_stops_at_an_incumbent_above_it():
    r = HighsSolver().solve(_max_abs_problem(), SolveOptions(cutoff=0.0, target=0.0))
    assert r.objective is not None and r.objective > 0.0
    assert r.status in (SolveStatus.TARGET, SolveStatus.OPTIMAL)


def test_pure_lp_reports_its_optimum_as_the_bound():
    """A model with no binaries is an LP: HiGHS leaves the MIP dual bound unset (regression)."""
    b = MilpBuilder()
    x = b.add_vars(np.array([-1.0]), np.array([2.0]))
    r = HighsSolver().solve(b.build(x.scale(-1.0) + Expr.constant(np.array([-0.5]))), SolveOptions())
    assert r.status is SolveStatus.OPTIMAL
    assert r.objective == pytest.approx(0.5) and r.upper_bound == pytest.approx(0.5)


@pytest.mark.parametrize("binaries", [0, 1, 3, 5])
def test_solve_objectives_agrees_with_solve(binaries: int):
    """Many objectives over one model (re-costed in place; at most ENUMERATE_BINARIES binaries enumerated as
    LPs, more branched): the same optimum and a point attaining it, objective by objective, as ``solve``."""
    from dataclasses import replace

    from verifier.solvers.highs_backend import ENUMERATE_BINARIES

    rng = np.random.default_rng(binaries)
    b = MilpBuilder()
    lo, hi = -np.ones(binaries + 2), np.ones(binaries + 2)
    x = b.add_vars(lo, hi)
    b.add_constraints(x.affine(rng.normal(size=(4, binaries + 2))), -np.inf, 1.0)  # a polytope around 0
    y = x.rows(slice(0, binaries))
    t = L1Norm.encode(b, y, lo[:binaries], hi[:binaries], EncodingStats()) if binaries else None
    n = b.num_cols
    milp = b.build(Expr(np.zeros((1, n)), np.zeros(1)))
    assert milp.num_binaries == binaries
    objectives = []
    for _ in range(12):
        c = np.concatenate([rng.normal(size=binaries + 2), np.zeros(n - binaries - 2)])
        if t is not None:
            c = c + rng.uniform(0.5, 2.0) * t.padded(n)[0]  # maximising |y| needs the binaries
        objectives.append((c, float(rng.normal())))
    many = HighsSolver().solve_objectives(milp, objectives, SolveOptions())
    for (c, offset), r in zip(objectives, many, strict=True):
        one = HighsSolver().solve(replace(milp, c=c, offset=offset), SolveOptions())
        assert r.status is SolveStatus.OPTIMAL and one.status is SolveStatus.OPTIMAL
        assert r.upper_bound == pytest.approx(one.upper_bound, abs=1e-9)
        assert float(c @ r.solution + offset) == pytest.approx(r.upper_bound, abs=1e-9)
    if 0 < binaries <= ENUMERATE_BINARIES:
        assert all("enumerated" in r.raw_status for r in many)


def test_solve_objectives_refuses_a_cutoff():
    with pytest.raises(ValueError, match="no cutoff"):
        HighsSolver().solve_objectives(_max_abs_problem(), [(np.ones(2), 0.0)], SolveOptions(cutoff=1.0))
