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


@pytest.mark.parametrize("binaries", [0, 1, 3, 5, 7, 8, 9])
def test_solve_objectives_agrees_with_solve(binaries: int):
    """Many objectives over one model (re-costed in place; few binaries enumerated as LPs (``enumerates``), more
    branched): the same optimum and a point attaining it, objective by objective, as ``solve``."""
    from dataclasses import replace

    from verifier.solvers.enumeration import enumerates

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
    assert all(("enumerated" in r.raw_status) is enumerates(milp) for r in many)
    assert enumerates(milp) is (0 < binaries <= 8)  # 4 + binaries rows: every model here up to 8 is small


def test_a_large_model_of_eight_binaries_is_branched():
    """The rule's work bound: 8 binaries over more than 40,000 / 256 = 156 rows are branched, 6 always enumerated."""
    from verifier.solvers.enumeration import enumerates

    def model(binaries: int, rows: int):
        b = MilpBuilder()
        x = b.add_vars(-np.ones(binaries), np.ones(binaries))
        b.add_constraints(x.affine(np.ones((rows, binaries))), -np.inf, 1.0)
        b.add_binaries(binaries)
        return b.build(Expr(np.zeros((1, b.num_cols)), np.zeros(1)))

    assert enumerates(model(8, 150)) and not enumerates(model(8, 200))
    assert enumerates(model(6, 2000)) and not enumerates(model(9, 10)) and not enumerates(model(0, 10))


def test_solve_objectives_refuses_a_cutoff():
    with pytest.raises(ValueError, match="no cutoff"):
        HighsSolver().solve_objectives(_max_abs_problem(), [(np.ones(2), 0.0)], SolveOptions(cutoff=1.0))
