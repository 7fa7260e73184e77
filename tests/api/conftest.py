"""Fixtures for the service tests: real servers on 127.0.0.1 (``api.testing.serve``) and certificates.

Servers are session-scoped and cheap to share: ``stub_url`` runs ``api.testing:stub_verify`` (solves of
known length, failures on purpose), ``real_url`` the real verifier (skipped if ``verifier.verify`` is
missing).  Test modules reach the helpers through the ``make_cert`` and ``poll`` fixtures.
"""

from __future__ import annotations

import copy
import importlib.util
import time
from collections.abc import Callable, Iterator
from typing import Any

import httpx
import pytest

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


@pytest.fixture(scope="session")
def real_url() -> Iterator[str]:
    """A server running the real verifier (2 workers, time limit cap 20 s)."""
    if importlib.util.find_spec("verifier.verify") is None:
        pytest.skip("verifier.verify is not available yet")
    with serve({"workers": 2, "max_time_limit_s": 20, "max_neurons": 256, "access_log": False}) as url:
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
