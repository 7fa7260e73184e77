"""``POST /verify`` with the real verifier: the answer is what ``python -m verifier verify --json`` prints."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import httpx
import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]


STABLE = ("status", "mode", "tolerance", "bounds")
"""Fields that must agree exactly; ``max_violation`` agrees to 1e-9.  Not compared: timings, node counts,
sub-problem counts (in prove mode, how many faces had started when the first counterexample stopped the
search depends on the number of parallel workers: the service runs 1 per process, the CLI 1 per core),
counterexample coordinates (symmetric ties may break either way), ``upper_bound`` of a violated
condition (prove mode stops at the first counterexample, so whether a bound was proven by then varies)
and, for a verified condition, the exact bound and worst value: the whole box races its faces, and
either side may finish first (each proves its own bound, on the faces or on the box); both bounds must
then be within the tolerance."""


def _assert_same_report(ours: dict[str, Any], cli: dict[str, Any]) -> None:
    assert set(ours) == set(cli) and ours["verified"] == cli["verified"] and ours["solver"] == cli["solver"]
    assert list(ours["conditions"]) == list(cli["conditions"])
    for name, mine in ours["conditions"].items():
        theirs = cli["conditions"][name]
        assert set(mine) == set(theirs)
        assert {k: mine[k] for k in STABLE} == {k: theirs[k] for k in STABLE}, name
        assert len(mine["counterexample"] or []) == len(theirs["counterexample"] or [])
        if mine["status"] == "verified":
            for report in (mine, theirs):  # a face plan's bound holds on the faces: the worst point may be inside
                assert report["upper_bound"] <= report["tolerance"], report
        else:
            assert mine["max_violation"] == pytest.approx(theirs["max_violation"], abs=1e-9)
        # issue 14 item 6: a point is a counterexample only when it violates, in both reports
        for report in (mine, theirs):
            assert (report["counterexample"] is not None) == (report["status"] == "violated"), report


def _cli_report(cert: dict[str, Any], tmp_path: Path) -> dict[str, Any]:
    path = tmp_path / "cert.json"
    path.write_text(json.dumps(cert))
    done = subprocess.run(
        [sys.executable, "-m", "verifier", "verify", "--json", "--quiet", "--time-limit", "20", str(path)],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=120, check=False,
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.parametrize(("a", "eps2", "verified"), [(0.5, 0.01, True), (2.0, 0.01, False), (0.5, 0.9, False)])
def test_verify_matches_the_cli(real_url, client, make_cert, tmp_path, a, eps2, verified):
    cert = make_cert(a=a, eps2=eps2)
    response = client.post(f"{real_url}/verify", json=cert)
    assert response.status_code == 200, response.text
    report = response.json()
    assert report["verified"] is verified
    assert set(report["conditions"]) == {"positivity", "decrease"}
    if not verified:
        decrease = report["conditions"]["decrease"]
        assert decrease["status"] == "violated"
        assert decrease["max_violation"] > 0
        assert len(decrease["counterexample"]) == 1
    _assert_same_report(report, _cli_report(cert, tmp_path))


def test_conditions_and_mode_are_honoured(real_url, client, make_cert):
    body = make_cert(a=2.0) | {"conditions": ["decrease"], "mode": "worst", "time_limit_s": 5}
    response = client.post(f"{real_url}/verify", json=body)
    assert response.status_code == 200, response.text
    report = response.json()
    assert list(report["conditions"]) == ["decrease"]
    assert report["conditions"]["decrease"]["mode"] == "worst"
    assert report["conditions"]["decrease"]["status"] == "violated"


def test_platoon_certificate(real_url, client):
    """A one-vehicle platoon (state: gap error, speed error) with a linear controller u = -k x and a
    diamond V = |x1| + |x2| network; whatever the verdict, the service answers a full report."""
    slope = 0.5
    out = 1.0 / (1.0 - slope)
    cert = {
        "system": {"kind": "platoon", "vehicles": 1, "dt": 0.1},
        "lyapunov": {
            "activation": {"negative_slope": slope},
            "layers": [{"weight": [[1, 0], [-1, 0], [0, 1], [0, -1]]}, {"weight": [[out] * 4]}],
        },
        "controller": {"layers": [{"weight": [[-0.5, -1.0]]}], "output_bounds": {"lower": [-3], "upper": [3]}},
        "region": {"lower": [-1, -1], "upper": [1, 1]},
        "eps1": 0.01,
        "eps2": 0.01,
    }
    response = client.post(f"{real_url}/verify", json=cert | {"time_limit_s": 10})
    assert response.status_code == 200, response.text
    assert set(response.json()["conditions"]) == {"positivity", "decrease"}


def test_cancelling_a_real_solve_stops_it(real_url, client, poll):
    """The closed-form 3-vehicle platoon case takes tens of seconds to prove: wait for its progress
    (HiGHS's best bound so far), cancel it mid-solve and check that its worker process is gone and
    replaced, and the report never arrives."""
    from verifier.model.known_cases import platoon_case

    before = set(client.get(f"{real_url}/health").json()["worker_pids"])
    body = platoon_case(3, True).certificate.model_dump(mode="json") | {"time_limit_s": 20}
    job_id = client.post(f"{real_url}/jobs", json=body).json()["id"]
    progress = poll(lambda: client.get(f"{real_url}/jobs/{job_id}").json()["progress"], timeout_s=30)
    assert progress["condition"] in ("positivity", "decrease") and progress["elapsed_s"] >= 0
    assert client.delete(f"{real_url}/jobs/{job_id}").json()["status"] == "cancelled"
    health = poll(lambda: (h := client.get(f"{real_url}/health").json())["busy"] == 0
                  and h["ready"] == h["workers"] and h)
    gone = before - set(health["worker_pids"])
    assert len(gone) == 1
    poll(lambda: not Path(f"/proc/{next(iter(gone))}").exists()
         or Path(f"/proc/{next(iter(gone))}/stat").read_text().split(") ", 1)[1][0] == "Z")
    job = client.get(f"{real_url}/jobs/{job_id}").json()
    assert job["status"] == "cancelled" and job["result"] is None


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="needs the ray extra")
def test_job_progress_under_ray(tmp_path, poll):
    """Issue 14 item 3: with ``ray_address`` set, a job's progress is reported (it stayed null), and it is
    the verifier's report: a bound valid for the condition, no violation on a verified certificate."""
    from api.testing import ServerProcess
    from verifier.model.known_cases import platoon_case

    server = ServerProcess(tmp_path, {"workers": 1, "ray_address": "local", "max_time_limit_s": 60,
                                      "access_log": False})
    url = server.start()
    try:
        with httpx.Client(base_url=url, timeout=60) as http:
            body = platoon_case(2, True).certificate.model_dump(mode="json") | {"time_limit_s": 30}
            job_id = http.post("/jobs", json=body).json()["id"]
            job = poll(lambda: (j := http.get(f"/jobs/{job_id}").json())["status"] not in ("queued", "running")
                       and j, timeout_s=150)
            assert job["status"] == "done" and job["result"]["verified"] is True, job
            progress = job["progress"]  # the last report written while it ran
            assert progress is not None and progress["condition"] in ("positivity", "decrease")
            assert progress["best_violation"] is None and progress["nodes"] >= 0
    finally:
        server.stop()


@pytest.mark.slow
def test_an_unreachable_ray_cluster_is_unavailable_not_a_verdict(tmp_path, make_cert, poll):
    """Issue 14 items 1 and 3 on the service side: a Ray cluster that cannot be reached is a 503 on
    /verify and a job failed as ``unavailable``, with the verifier's one-line reason; never a report."""
    from api.testing import ServerProcess

    server = ServerProcess(tmp_path, {"workers": 1, "ray_address": "127.0.0.1:1", "max_time_limit_s": 20,
                                      "access_log": False})
    url = server.start()
    try:
        with httpx.Client(base_url=url, timeout=60) as http:
            response = http.post("/verify", json=make_cert())
            assert response.status_code == 503, response.text
            assert "127.0.0.1:1" in response.json()["detail"]
            job_id = http.post("/jobs", json=make_cert()).json()["id"]
            job = poll(lambda: (j := http.get(f"/jobs/{job_id}").json())["status"] == "failed" and j, timeout_s=60)
            assert job["error"]["code"] == "unavailable" and job["result"] is None
    finally:
        server.stop()
