"""Sub-problems on a (local, in-process) Ray cluster give the same verdicts as local threads."""

from __future__ import annotations

import pytest

from verifier.known_cases import platoon_case
from verifier.options import VerifyOptions
from verifier.results import Status
from verifier.verify import verify_certificate

ray = pytest.importorskip("ray")


@pytest.fixture(scope="module")
def local_cluster():
    from verifier.ray_executor import connect

    connect("local")
    yield
    ray.shutdown()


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
