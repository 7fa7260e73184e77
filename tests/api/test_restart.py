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


@pytest.mark.parametrize("max_attempts", [2, 1])
def test_sigkill_and_restart_mid_job(tmp_path, make_cert, poll, max_attempts):
    settings = STUB | {"max_attempts": max_attempts}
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
            workers = http.get("/health").json()["worker_pids"]
    finally:
        first.kill()
    poll(lambda: not any(_alive(pid) for pid in workers), timeout_s=10)

    second = ServerProcess(tmp_path, settings)
    url = second.start()
    try:
        with httpx.Client(base_url=url, timeout=30) as http:
            assert http.get(f"/jobs/{finished}").json()["result"] == report
            if max_attempts == 1:
                job = http.get(f"/jobs/{running}").json()
                assert job["status"] == "failed" and job["error"]["code"] == "interrupted"
            else:
                job = poll(lambda: (j := http.get(f"/jobs/{running}").json())["attempts"] == 2 and j)
                assert job["status"] == "running"
                assert http.get(f"/jobs/{waiting}").json()["status"] == "queued"
                assert http.delete(f"/jobs/{running}").status_code == 200
            done = poll(lambda: (j := http.get(f"/jobs/{waiting}").json())["status"] == "done" and j)
            assert done["result"]["verified"] is True
    finally:
        second.stop()
