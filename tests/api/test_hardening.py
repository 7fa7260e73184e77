"""Regression tests for issue 11 (service hardening), each against a real uvicorn on 127.0.0.1."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import time
from collections.abc import Iterator

import httpx
import pytest

from api.__main__ import auth_warning
from api.jobs.store import JobStore
from api.settings import Settings
from api.testing import ServerProcess
from api.web.schemas import parse_verify_body

STUB = {"verify_target": "api.testing:stub_verify", "access_log": False, "deadline_grace_s": 1}


def _children(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True, check=False)
    return [int(p) for p in out.stdout.split()]


def _kill(pid: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGKILL)


@pytest.fixture(scope="module")
def two_workers(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    """A stub server with two workers, shared by the tests that kill them (each starts once it is idle)."""
    server = ServerProcess(tmp_path_factory.mktemp("two-workers"), STUB | {"workers": 2})
    server.start()
    yield server
    server.stop()


@pytest.mark.slow
@pytest.mark.parametrize("with_forkserver", [False, True])
def test_dead_idle_workers_are_replaced_and_no_request_fails(two_workers, make_cert, poll, idle, with_forkserver):
    """Item 1: kill -9 the idle workers (and the forkserver): /health stops listing them, says degraded
    until replaced, and every request right after the kill still succeeds."""
    old = idle(two_workers.url)["worker_pids"]
    with httpx.Client(base_url=two_workers.url, timeout=30) as http:
        assert len(old) == 2
        forkservers = [p for p in _children(two_workers.pid) if p not in old] if with_forkserver else []
        for pid in old + forkservers:
            _kill(pid)
        answers = [http.post("/verify", json=make_cert()) for _ in range(4)]  # at once, before any check
        assert [a.status_code for a in answers] == [200] * 4, [a.text for a in answers]
        health = poll(lambda: (h := http.get("/health").json())["ready"] == 2 and h, timeout_s=30)
        assert health["status"] == "ok" and not set(health["worker_pids"]) & set(old)
        job = http.post("/jobs", json=make_cert()).json()["id"]
        assert poll(lambda: http.get(f"/jobs/{job}").json()["status"] == "done")


@pytest.mark.slow
def test_health_reports_only_live_workers(single_url, poll):
    with httpx.Client(base_url=single_url, timeout=30) as http:
        (pid,) = http.get("/health").json()["worker_pids"]
        _kill(pid)
        seen = poll(lambda: (h := http.get("/health").json())["worker_pids"] != [pid] and h, timeout_s=10)
        assert pid not in seen["worker_pids"]
        assert seen["status"] == "degraded" or seen["ready"] == 1


def test_over_capacity_answers_503_before_parsing(single_url, make_cert, poll):
    """Item 2: with the queue full, a body (here one that is not even JSON) gets 503, not 400."""
    with httpx.Client(base_url=single_url, timeout=30) as http:
        busy = http.post("/jobs", json=make_cert(stub={"sleep_s": 30})).json()["id"]
        poll(lambda: http.get("/health").json()["busy"] == 1)
        junk = b"{" + b" " * 50_000  # would be a 400 if parsed
        for endpoint in ("/verify", "/jobs"):
            response = http.post(endpoint, content=junk, headers={"content-type": "application/json"})
            assert response.status_code == 503, response.text
            assert response.headers["retry-after"]
        assert http.delete(f"/jobs/{busy}").status_code == 200


def test_a_queued_job_holds_one_compressed_copy():
    """Item 2: the parsed request is a TaskSpec holding only compressed JSON bytes (no models)."""
    doc = {
        "system": {"kind": "linear", "A": [[0.5, 0.0], [0.0, 0.5]], "B": [[0.0], [0.0]]},
        "lyapunov": {"layers": [{"weight": [[0.1 * (i % 7), -0.2] for i in range(200)]},
                                {"weight": [[1.0] * 200]}]},
        "controller": {"layers": [{"weight": [[0.0, 0.0]]}]},
        "region": {"lower": [-1.0, -1.0], "upper": [1.0, 1.0]},
        "eps1": 0.01, "eps2": 0.01,
    }
    raw = json.dumps(doc).encode()
    spec = parse_verify_body(raw, Settings())
    assert isinstance(spec.certificate, bytes) and len(spec.certificate) < len(raw)
    assert spec.document()["lyapunov"]["layers"][0]["weight"][3] == [0.30000000000000004, -0.2]
    assert spec.neurons == 200


@pytest.mark.slow
def test_submit_and_cancel_does_not_grow_the_store(tmp_path, make_cert):
    """Item 3: cancelled jobs keep no specification; status reads stay fast."""
    db = tmp_path / "jobs.sqlite3"
    server = ServerProcess(tmp_path, STUB | {"workers": 1, "max_body_bytes": 1_000_000, "db_path": db})
    url = server.start()
    padding = {"padding": [round(0.001 * i, 3) for i in range(100_000)]}  # ~700 kB, ~210 kB compressed
    body = json.dumps(make_cert(metadata=padding)).encode()  # encoded once: the server's work is the test
    try:
        with httpx.Client(base_url=url, timeout=30) as http:
            http.post("/jobs", json=make_cert(stub={"sleep_s": 60}))  # keep the worker busy: jobs stay queued
            size = sum(p.stat().st_size for p in tmp_path.glob("jobs.sqlite3*"))
            for _ in range(10):
                job = http.post("/jobs", content=body, headers={"content-type": "application/json"}).json()["id"]
                started = time.perf_counter()
                assert http.get(f"/jobs/{job}").status_code == 200
                assert time.perf_counter() - started < 0.5
                assert http.delete(f"/jobs/{job}").status_code == 200
        server.stop()
        grown = sum(p.stat().st_size for p in tmp_path.glob("jobs.sqlite3*")) - size
        assert grown < 1_000_000, grown  # one job's worth at most; before: ~2.5x the body per cycle, kept
    finally:
        server.stop()


@pytest.mark.slow
def test_recovered_jobs_obey_the_new_limits(tmp_path, make_cert, poll):
    """Item 7: a job queued under generous limits fails clearly after a restart with tighter ones.  The
    jobs are left queued in the store as a server with ``max_time_limit_s`` 120 leaves them (parsed by
    its ``parse_verify_body``, written by ``JobStore.create``: what ``POST /jobs`` does); restarting on a
    store a killed server left is ``test_restart``'s subject."""
    generous = Settings(max_time_limit_s=120)
    store = JobStore(tmp_path / "jobs.sqlite3")
    long_job, fine_job = "1" * 32, "2" * 32
    for job_id, limit in ((long_job, 120), (fine_job, 2)):
        store.create(job_id, parse_verify_body(json.dumps(make_cert() | {"time_limit_s": limit}).encode(), generous))
    store.close()
    second = ServerProcess(tmp_path, STUB | {"workers": 1, "max_time_limit_s": 5})
    url = second.start()
    try:
        with httpx.Client(base_url=url, timeout=30) as http:
            job = http.get(f"/jobs/{long_job}").json()
            assert job["status"] == "failed" and job["error"]["code"] == "invalid", job
            assert job["error"]["errors"][0]["field"] == "time_limit_s"
            assert "5 s" in job["error"]["errors"][0]["message"]
            assert poll(lambda: http.get(f"/jobs/{fine_job}").json()["status"] == "done")
    finally:
        second.stop()


@pytest.mark.parametrize("case", ["directory", "under-a-file"])
def test_bad_store_path_is_one_line_and_exit_2(tmp_path, case, main_exit_2):
    """Item 6: checked before listening; no traceback, no port file."""
    if case == "directory":
        db = tmp_path / "store"
        db.mkdir()
    else:
        (tmp_path / "file").write_text("x")
        db = tmp_path / "file" / "jobs.sqlite3"
    assert str(db) in main_exit_2(db, tmp_path)


def test_slow_request_head_is_cut_off(single_url):
    """Item 8: a client that never finishes its headers is disconnected after header_timeout_s (1 s)."""
    port = int(single_url.rsplit(":", 1)[1])
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        sock.sendall(b"POST /verify HTTP/1.1\r\nHost: 127.0.0.1\r\n")
        started = time.monotonic()
        assert sock.recv(1024) == b""  # closed by the server (a timeout here would raise)
        assert time.monotonic() - started < 5
    with httpx.Client(base_url=single_url, timeout=10) as http:  # complete requests are unaffected
        assert http.get("/health").status_code == 200


@pytest.mark.slow
def test_unparsable_requests_get_the_json_error_shape(stub_url):
    """A header h11 rejects (schemathesis sent ``content-length: /health``) is a JSON 400, as documented."""
    port = int(stub_url.rsplit(":", 1)[1])
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        sock.sendall(b"GET /jobs/x HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: /health\r\n\r\n")
        reply = b""
        while chunk := sock.recv(4096):
            reply += chunk
    head, _, body = reply.partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 400") and b"content-type: application/json" in head.lower(), reply
    assert json.loads(body)["detail"] == "invalid HTTP request"


def test_connection_limits_are_on_by_default():
    settings = Settings()
    assert settings.max_connections is not None and settings.header_timeout_s > 0 and settings.keep_alive_s > 0


def test_auth_off_on_a_public_host_warns():
    """Item 8: no token (or an empty LYAPCERT_API_TOKEN) on a non-loopback host is warned about."""
    assert auth_warning(Settings(host="127.0.0.1"), {}) is None
    assert auth_warning(Settings(host="0.0.0.0", token="s3cret"), {}) is None
    assert "authentication is off" in auth_warning(Settings(host="0.0.0.0"), {})
    assert "set but empty" in auth_warning(Settings.from_env({"LYAPCERT_API_TOKEN": "", "LYAPCERT_API_HOST": "::"}),
                                           {"LYAPCERT_API_TOKEN": ""})


@pytest.mark.slow
def test_docs_work_offline(stub_url):
    """Issue 14 item 9: /docs and /redoc reference only assets this server serves itself."""
    with httpx.Client(base_url=stub_url, timeout=30) as http:
        for page in ("/docs", "/redoc"):
            response = http.get(page)
            assert response.status_code == 200
            html = response.text
            assert "http://" not in html and "https://" not in html, html
            refs = [part.split('"', 1)[0] for part in html.split('src="')[1:] + html.split('href="')[1:]]
            refs += [part.split("'", 1)[0] for part in html.split("url: '")[1:]]
            assert refs, html
            for ref in refs:
                assert ref.startswith("/"), ref
                assert http.get(ref).status_code == 200, ref
        assert http.get("/openapi.json").status_code == 200

