"""A server killed with SIGKILL mid-job and restarted on the same SQLite file loses nothing: finished
results are still served, the interrupted job is re-queued (or failed as interrupted on its last
attempt), queued jobs still run, and the killed server's workers do not outlive it."""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest

from api.testing import ServerProcess

STUB = {"verify_target": "api.testing:stub_verify", "workers": 1, "access_log": False}


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(") ", 1)[1][0]
    except (FileNotFoundError, IndexError):
        return False
    return state != "Z"


def _kill_and_wait(server: ServerProcess, http: httpx.Client, poll) -> None:
    """SIGKILL the server; its workers must exit by themselves (their lifeline pipe closes)."""
    workers = http.get("/health").json()["worker_pids"]
    server.kill()
    poll(lambda: not any(_alive(pid) for pid in workers), timeout_s=10)


@pytest.mark.slow
def test_sigkill_and_restart_mid_job(tmp_path, make_cert, poll):
    """Three servers in turn on one store, each killed with SIGKILL (``max_attempts`` 2): the second
    re-queues the interrupted job (its second attempt), the third fails it as interrupted (its attempts
    used up) and still runs the job that waited behind it through both kills."""
    settings = STUB | {"max_attempts": 2}
    first = ServerProcess(tmp_path, settings)
    url = first.start()
    try:
        with httpx.Client(base_url=url, timeout=30) as http:
            finished = http.post("/jobs", json=make_cert(stub={"status": "violated"})).json()["id"]
            poll(lambda: http.get(f"/jobs/{finished}").json()["status"] == "done")
            report = http.get(f"/jobs/{finished}").json()["result"]
            running = http.post("/jobs", json=make_cert(stub={"sleep_s": 60})).json()["id"]
            poll(lambda: http.get(f"/jobs/{running}").json()["status"] == "running")
            waiting = http.post("/jobs", json=make_cert()).json()["id"]
            assert http.get(f"/jobs/{waiting}").json()["status"] == "queued"
            _kill_and_wait(first, http, poll)
    finally:
        first.kill()

    second = ServerProcess(tmp_path, settings)
    url = second.start()
    try:
        with httpx.Client(base_url=url, timeout=30) as http:
            assert http.get(f"/jobs/{finished}").json()["result"] == report
            job = poll(lambda: (j := http.get(f"/jobs/{running}").json())["attempts"] == 2 and j)
            assert job["status"] == "running"
            assert http.get(f"/jobs/{waiting}").json()["status"] == "queued"
            _kill_and_wait(second, http, poll)
    finally:
        second.kill()

    third = ServerProcess(tmp_path, settings)
    url = third.start()
    try:
        with httpx.Client(base_url=url, timeout=30) as http:
            assert http.get(f"/jobs/{finished}").json()["result"] == report
            job = http.get(f"/jobs/{running}").json()
            assert job["status"] == "failed" and job["error"]["code"] == "interrupted", job
            assert job["attempts"] == 2 and "last of 2 attempts" in job["error"]["message"]
            done = poll(lambda: (j := http.get(f"/jobs/{waiting}").json())["status"] == "done" and j)
            assert done["result"]["verified"] is True and done["attempts"] == 1
    finally:
        third.stop()
