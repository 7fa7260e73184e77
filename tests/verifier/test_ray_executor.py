"""Sub-problems on a (local, in-process) Ray cluster give the same verdicts as local threads."""

from __future__ import annotations

import pytest

from verifier.model.known_cases import platoon_case
from verifier.options import VerifyOptions
from verifier.results import Status
from verifier.verify import verify_certificate

ray = pytest.importorskip("ray")

# one worker runs the whole module: one local cluster (starting one costs 15-20 s; with the tests spread over
# both xdist workers each started its own)
pytestmark = pytest.mark.xdist_group("ray-local-cluster")


@pytest.fixture(scope="module")
def local_cluster():
    from verifier.solvers.ray_executor import connect

    connect("local")
    yield
    ray.shutdown()


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["prove", "worst"])
@pytest.mark.parametrize("holds", [True, False])
def test_ray_matches_threads(local_cluster, mode, holds):
    case = platoon_case(2, holds)
    on_ray = verify_certificate(case.certificate, VerifyOptions.of(mode=mode, ray_address="local"))
    local = verify_certificate(case.certificate, VerifyOptions.of(mode=mode, split="faces"))
    assert on_ray.verified is local.verified is holds
    for name, res in on_ray.conditions.items():
        ref = local.conditions[name]
        assert res.status is ref.status
        assert res.subproblems == ref.subproblems or mode == "prove"
        if mode == "worst" and res.status is Status.VIOLATED:
            assert res.max_violation == pytest.approx(ref.max_violation, abs=1e-9)


@pytest.mark.slow
def test_ray_reports_progress(local_cluster):
    """Under Ray the progress callback hears each finished task: a valid bound that only moves down."""
    seen = []
    case = platoon_case(2, True)
    res = verify_certificate(case.certificate, VerifyOptions.of(
        conditions=("decrease",), mode="worst", ray_address="local", progress=seen.append)).conditions["decrease"]
    assert seen[0].best_bound is None and seen[0].elapsed_s == 0.0  # the condition's start (no bound yet)
    seen = seen[1:]
    assert res.status is Status.VERIFIED and len(seen) >= res.subproblems
    bounds = [p.best_bound for p in seen]
    assert all(b is not None for b in bounds) and all(b2 <= b1 for b1, b2 in zip(bounds, bounds[1:], strict=False))
    assert bounds[-1] <= res.tolerance and all(p.best_violation is None for p in seen)
