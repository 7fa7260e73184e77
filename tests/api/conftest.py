"""Fixtures for the service tests: real servers on 127.0.0.1 (``api.testing.serve``) and certificates.

Servers are session-scoped and cheap to share (starting one costs seconds): ``stub_url`` runs
``api.testing:stub_verify`` (solves of known length, failures on purpose), ``single_url`` the stub on one
worker with no queue and short timeouts, ``real_url`` the real verifier (skipped if ``verifier.verify`` is
missing).  Tests that kill workers or fill the queue share a server too: ``single_url`` (and ``idle``,
for a module's own server) waits before each test until every worker is ready and nothing runs or waits.
Test modules reach the helpers through the ``make_cert`` and ``poll`` fixtures.
"""

from __future__ import annotations

import copy
import importlib.util
import logging
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from api.__main__ import main
from api.testing import serve

STUB = "api.testing:stub_verify"

STUB_SETTINGS: dict[str, Any] = {
    "verify_target": STUB,
    "workers": 2,
    "queue_size": 8,
    "max_time_limit_s": 30,
    "max_neurons": 64,
    "max_body_bytes": 64 * 1024,
    "deadline_grace_s": 1,
    "access_log": False,
}

SLOPE = 0.5


def abs_certificate(a: float = 0.5, eps2: float = 0.01, stub: dict[str, Any] | None = None) -> dict[str, Any]:
    """x+ = a x with a zero controller and V(x) = |x| as a leaky-ReLU network (slope 0.5): hidden weights
    [[1], [-1]], output [[1/(1-s), 1/(1-s)]].  Verified for |a| < 1 with small eps; violated for a = 2 or
    eps2 > 1 - |a|.  ``stub`` goes to ``metadata.stub`` (read by ``api.testing.stub_verify``)."""
    out = 1.0 / (1.0 - SLOPE)
    cert: dict[str, Any] = {
        "format": "lyapcert/v1",
        "system": {"kind": "linear", "A": [[a]], "B": [[0.0]]},
        "lyapunov": {
            "activation": {"kind": "leaky_relu", "negative_slope": SLOPE},
            "layers": [{"weight": [[1.0], [-1.0]]}, {"weight": [[out, out]]}],
        },
        "controller": {"layers": [{"weight": [[0.0]]}]},
        "region": {"lower": [-1.0], "upper": [1.0]},
        "eps1": 0.01,
        "eps2": eps2,
    }
    if stub is not None:
        cert["metadata"] = {"stub": stub}
    return cert


@pytest.fixture(scope="session")
def make_cert() -> Callable[..., dict[str, Any]]:
    """``make_cert(a=0.5, eps2=0.01, stub=None, **top_level_overrides)``: a fresh certificate dict."""

    def make(a: float = 0.5, eps2: float = 0.01, stub: dict[str, Any] | None = None, **extra: Any) -> dict:
        cert = abs_certificate(a, eps2, stub)
        cert.update(copy.deepcopy(extra))
        return cert

    return make


def wait_until(predicate: Callable[[], Any], timeout_s: float = 20.0, interval_s: float = 0.05) -> Any:
    """Poll ``predicate`` until it returns something truthy (returned); fail after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"condition not met within {timeout_s} s (last value {value!r})")
        time.sleep(interval_s)


@pytest.fixture(scope="session")
def poll() -> Callable[..., Any]:
    """``poll(predicate, timeout_s=20)``: see ``wait_until``."""
    return wait_until


@pytest.fixture(scope="session")
def stub_url() -> Iterator[str]:
    """A server running the stub verifier (2 workers, small caps: see ``STUB_SETTINGS``)."""
    with serve(STUB_SETTINGS) as url:
        yield url


SINGLE_SETTINGS: dict[str, Any] = {
    "verify_target": STUB,
    "workers": 1,
    "queue_size": 0,
    "header_timeout_s": 1.0,
    "result_ttl_s": 1.0,
    "deadline_grace_s": 1,
    "access_log": False,
}
"""One worker and no queue (a second solve is refused with 503 while one runs), request heads cut off
after 1 s, finished results deleted after 1 s."""


@pytest.fixture(scope="session")
def single_server() -> Iterator[str]:
    with serve(SINGLE_SETTINGS) as url:
        yield url


def wait_idle(url: str, timeout_s: float = 30.0) -> dict[str, Any]:
    """Wait until the server at ``url`` has every worker ready and nothing running or waiting; returns
    its ``/health``."""
    with httpx.Client(base_url=url, timeout=10.0) as http:
        return wait_until(lambda: (h := http.get("/health").json())["ready"] == h["workers"]
                          and h["busy"] == 0 and h["queued"] == 0 and h, timeout_s=timeout_s)


@pytest.fixture(scope="session")
def idle() -> Callable[..., dict[str, Any]]:
    """``idle(url, timeout_s=30)``: see ``wait_idle``."""
    return wait_idle


@pytest.fixture()
def single_url(single_server: str) -> str:
    """The ``SINGLE_SETTINGS`` server (shared by the session), idle with its worker ready."""
    wait_idle(single_server)
    return single_server


@pytest.fixture(scope="session")
def real_url() -> Iterator[str]:
    """A server running the real verifier (2 workers, time limit cap 30 s, the default neuron cap)."""
    if importlib.util.find_spec("verifier.verify") is None:
        pytest.skip("verifier.verify is not available yet")
    with serve({"workers": 2, "max_time_limit_s": 30, "access_log": False}) as url:
        yield url


@pytest.fixture()
def client() -> Iterator[httpx.Client]:
    with httpx.Client(timeout=30.0) as c:
        yield c


def job_status(client: httpx.Client, url: str, job_id: str) -> dict[str, Any]:
    response = client.get(f"{url}/jobs/{job_id}")
    assert response.status_code == 200, response.text
    return response.json()


@pytest.fixture(scope="session")
def get_job() -> Callable[[httpx.Client, str, str], dict[str, Any]]:
    """``get_job(client, url, job_id)``: the job's JSON (asserting 200)."""
    return job_status


@pytest.fixture()
def main_exit_2(
    capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> Callable[[Path, Path], str]:
    """``main_exit_2(db, workdir)``: run ``python -m api``'s ``main`` in this process (no interpreter to
    start, nothing to import) with the store ``db`` set in the environment as a server reads it and no
    other ``LYAPCERT_API_*`` variable.  It must return 2 before listening (no port file in ``workdir``),
    print one line on stderr and nothing else, and log nothing at WARNING or above (what a server
    process would print to stderr); an exception fails the test as a traceback would.  Returns the line.
    A store it could lock stays locked by this process (``lock_store`` holds it for the process's life).
    ``test_a_second_server_on_the_same_store_exits_2`` runs the same exit as a process of its own."""

    def run(db: Path, workdir: Path) -> str:
        for name in [k for k in os.environ if k.startswith("LYAPCERT_API_")]:
            monkeypatch.delenv(name)
        monkeypatch.setenv("LYAPCERT_API_DB_PATH", str(db))
        port_file = workdir / "port"
        capsys.readouterr()
        code = main(["--host", "127.0.0.1", "--port", "0", "--port-file", str(port_file)])
        out, err = capsys.readouterr()
        assert code == 2 and out == "", (code, out, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and err == lines[0] + "\n" and "Traceback" not in err, err
        assert not [r for r in caplog.records if r.levelno >= logging.WARNING], caplog.text
        assert not port_file.exists()
        return lines[0]

    return run
