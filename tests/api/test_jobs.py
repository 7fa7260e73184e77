"""Jobs: submit (202 + Location), poll with progress, results, real cancellation, failures, capacity."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator

import httpx
import pytest


@pytest.fixture(scope="module")
def http(stub_url: str) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=stub_url, timeout=30.0) as client:
        yield client


def _submit(http: httpx.Client, body: dict) -> str:
    response = http.post("/jobs", json=body)
    assert response.status_code == 202, response.text
    job = response.json()
    assert response.headers["location"] == f"/jobs/{job['id']}"
    assert job["status"] in ("queued", "running")
    return job["id"]


def _job(http: httpx.Client, job_id: str) -> dict:
    response = http.get(f"/jobs/{job_id}")
    assert response.status_code == 200, response.text
    return response.json()


def _until_status(http: httpx.Client, job_id: str, statuses: tuple[str, ...], poll) -> dict:
    return poll(lambda: (job := _job(http, job_id))["status"] in statuses and job)


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ", 1)[1][0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


@pytest.mark.slow
def test_job_runs_with_progress_and_returns_the_report(http, make_cert, poll):
    job_id = _submit(http, make_cert(stub={"sleep_s": 0.6}) | {"conditions": ["decrease"], "time_limit_s": 5})
    running = _until_status(http, job_id, ("running",), poll)
    assert running["attempts"] == 1 and running["started_at"] is not None
    progress = poll(lambda: _job(http, job_id)["progress"])
    assert progress["condition"] == "decrease"
    assert progress["elapsed_s"] >= 0 and progress["best_bound"] is not None and progress["nodes"] >= 1
    done = _until_status(http, job_id, ("done",), poll)
    assert done["result"]["verified"] is True
    assert list(done["result"]["conditions"]) == ["decrease"]
    assert done["error"] is None and done["finished_at"] >= done["started_at"]
    assert done["conditions"] == ["decrease"] and done["time_limit_s"] == 5


@pytest.mark.slow
def test_job_progress_is_the_verifiers_report_unchanged(http, make_cert, poll):
    """Issue 14 item 4, job side: each progress the job shows is one report of the verifier, whole (the
    stub reports best_bound = 1/nodes and no violation), so the bound only moves toward the answer and
    best_violation stays null for a run that finds none."""
    job_id = _submit(http, make_cert(stub={"sleep_s": 1.5}) | {"conditions": ["decrease"], "time_limit_s": 5})
    seen = []
    deadline = time.monotonic() + 20
    while (job := _job(http, job_id))["status"] != "done" and time.monotonic() < deadline:
        if job["progress"] is not None:
            seen.append(job["progress"])
        time.sleep(0.1)
    assert len(seen) >= 3, seen
    for progress in seen:
        assert progress["best_bound"] == pytest.approx(1.0 / progress["nodes"]) and progress["best_violation"] is None
    bounds = [p["best_bound"] for p in seen]
    assert bounds == sorted(bounds, reverse=True)


def test_violated_job(http, make_cert, poll):
    job_id = _submit(http, make_cert(stub={"status": "violated"}))
    done = _until_status(http, job_id, ("done",), poll)
    assert done["result"]["verified"] is False
    assert done["result"]["conditions"]["decrease"]["status"] == "violated"


def test_cancel_running_job_kills_its_worker(http, make_cert, poll):
    before = set(http.get("/health").json()["worker_pids"])
    job_id = _submit(http, make_cert(stub={"sleep_s": 60}))
    _until_status(http, job_id, ("running",), poll)
    response = http.delete(f"/jobs/{job_id}")
    assert response.status_code == 200, response.text
    assert response.json()["status"] == "cancelled"
    # the solving process is gone and a fresh one took its place
    health = poll(lambda: (h := http.get("/health").json())["ready"] == h["workers"] and h["busy"] == 0 and h)
    after = set(health["worker_pids"])
    killed = before - after
    assert len(killed) == 1 and not any(_alive(pid) for pid in killed)
    assert _job(http, job_id)["status"] == "cancelled"
    # idempotent, and the freed worker takes new work at once
    assert http.delete(f"/jobs/{job_id}").status_code == 200
    assert http.post("/verify", json=make_cert()).status_code == 200


def test_cancel_queued_job(http, make_cert, poll):
    blockers = [_submit(http, make_cert(stub={"sleep_s": 60})) for _ in range(2)]  # both workers busy
    for job_id in blockers:
        _until_status(http, job_id, ("running",), poll)
    queued = _submit(http, make_cert())
    assert _job(http, queued)["status"] == "queued"
    assert http.delete(f"/jobs/{queued}").json()["status"] == "cancelled"
    for job_id in blockers:
        assert http.delete(f"/jobs/{job_id}").status_code == 200
    assert _job(http, queued)["started_at"] is None
    poll(lambda: (h := http.get("/health").json())["busy"] == 0 and h["ready"] == h["workers"])


def test_cancel_finished_job_conflicts(http, make_cert, poll):
    job_id = _submit(http, make_cert())
    _until_status(http, job_id, ("done",), poll)
    response = http.delete(f"/jobs/{job_id}")
    assert response.status_code == 409
    assert response.json()["errors"][0]["field"] == "job_id"


@pytest.mark.parametrize(
    ("stub", "code", "verify_status"),
    [({"crash": True}, "crashed", 500), ({"raise": "boom"}, "internal", 500)],
    ids=["worker-crash", "verifier-exception"],
)
def test_failures_are_reported_and_workers_recover(http, make_cert, poll, stub, code, verify_status):
    body = make_cert(stub=stub) | {"time_limit_s": 0.2, "conditions": ["decrease"]}
    job_id = _submit(http, body)
    failed = _until_status(http, job_id, ("failed",), poll)
    assert failed["error"]["code"] == code, failed
    response = http.post("/verify", json=body)
    assert response.status_code == verify_status, response.text
    assert response.json()["detail"]
    poll(lambda: (h := http.get("/health").json())["busy"] == 0 and h["ready"] == h["workers"])
    assert http.post("/verify", json=make_cert()).json()["verified"] is True


@pytest.mark.slow
def test_over_capacity_is_refused_with_503_and_health_stays_fast(single_url, make_cert, poll):
    """One worker, no queue (``SINGLE_SETTINGS``): while it solves, solves are refused."""
    with httpx.Client(base_url=single_url, timeout=30.0) as http:
        busy = _submit(http, make_cert(stub={"sleep_s": 30}))
        _until_status(http, busy, ("running",), poll)
        for endpoint in ("/jobs", "/verify"):
            response = http.post(endpoint, json=make_cert())
            assert response.status_code == 503, response.text
            assert int(response.headers["retry-after"]) > 0
        started = time.monotonic()
        assert http.get("/health").json()["busy"] == 1
        assert time.monotonic() - started < 1.0
        assert http.delete(f"/jobs/{busy}").status_code == 200
        poll(lambda: http.get("/health").json()["ready"] == 1)
        assert http.post("/verify", json=make_cert()).status_code == 200


@pytest.mark.slow
def test_finished_results_expire(single_url, make_cert, poll):
    """``result_ttl_s`` 1 (``SINGLE_SETTINGS``): a finished job is gone soon after."""
    with httpx.Client(base_url=single_url, timeout=30.0) as http:
        job_id = _submit(http, make_cert())
        _until_status(http, job_id, ("done",), poll)
        poll(lambda: http.get(f"/jobs/{job_id}").status_code == 404, timeout_s=10)


def test_sync_verify_client_disconnect_frees_the_worker(stub_url, make_cert, poll):
    with httpx.Client(base_url=stub_url, timeout=0.5) as short, pytest.raises(httpx.ReadTimeout):
        short.post("/verify", json=make_cert(stub={"sleep_s": 60}))
    with httpx.Client(base_url=stub_url, timeout=30.0) as http:
        poll(lambda: http.get("/health").json()["busy"] == 0, timeout_s=15)


def test_pid_helper_sees_this_process():
    assert _alive(os.getpid())
