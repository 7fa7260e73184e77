"""Progress and time limits: a bound valid for the whole condition that only moves toward the answer,
only confirmed violations, and a time limit that holds, with the best valid bound in the result."""

from __future__ import annotations

import time

import numpy as np
import pytest

from verifier.compiled.problem import Problem
from verifier.model.known_cases import platoon_case
from verifier.options import VerifyOptions
from verifier.results import Progress, Status
from verifier.verify import verify_certificate


@pytest.mark.slow
@pytest.mark.parametrize("holds", [True, False])
@pytest.mark.parametrize("split", ["auto", "faces", "none"])
def test_progress_bound_is_monotone_valid_and_violations_confirmed(holds, split):
    case = platoon_case(2, holds)
    seen: list[Progress] = []
    options = VerifyOptions.of(conditions=("decrease",), mode="worst", split=split, workers=2,
                               progress=seen.append)
    res = verify_certificate(case.certificate, options).conditions["decrease"]
    assert seen, "a run of several sub-problems reports progress"
    bounds = [p.best_bound for p in seen if p.best_bound is not None]
    assert bounds and all(b2 <= b1 for b1, b2 in zip(bounds, bounds[1:], strict=False))
    truth = res.max_violation if res.status is Status.VIOLATED else 0.0  # V(f(0)) - (1-eps2) V(0) = 0
    assert all(b >= truth - 1e-6 for b in bounds)  # valid for the whole condition at every report
    problem = Problem.from_certificate(case.certificate)
    for p in seen:
        assert p.best_violation is None or p.best_violation > 0.0
    if holds:
        assert all(p.best_violation is None for p in seen)
    else:
        assert res.status is Status.VIOLATED
        assert problem.violation("decrease", np.array(res.counterexample))[0] == pytest.approx(res.max_violation)


@pytest.mark.parametrize("split", ["none", "auto"])
def test_time_limit_holds_and_unknown_carries_a_valid_bound(split):
    # its decrease MILP takes minutes with the paper's binaries (with the reductions, the graph encoding of
    # its linear controller proves it in about a second)
    case = platoon_case(5, True)
    limit = 1.0
    start = time.perf_counter()
    res = verify_certificate(case.certificate, VerifyOptions.of(
        conditions=("decrease",), split=split, time_limit_s=limit, reductions=False)).conditions["decrease"]
    wall = time.perf_counter() - start
    assert res.status is Status.UNKNOWN and res.ran_out == "time_limit"
    assert wall <= limit + 2.0, f"{wall:.2f} s for a {limit} s limit"  # slack: thread joins, HiGHS clean-up
    assert res.upper_bound is not None and res.upper_bound >= 0.0  # valid: the max is 0, at the origin
    assert res.message.startswith("time limit of 1 s reached")
    assert res.counterexample is None
