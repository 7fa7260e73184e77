"""Every class of bad input gets a 4xx JSON answer naming the field, on both ``/verify`` and ``/jobs``,
and leaves the server healthy with every worker ready."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable, Iterator
from typing import Any

import httpx
import pytest

from api.testing import REPO_ROOT

ENDPOINTS = ["/verify", "/jobs"]


def _set(path: list[Any], value: Any) -> Callable[[dict[str, Any]], None]:
    def edit(cert: dict[str, Any]) -> None:
        target = cert
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value

    return edit


def _drop(key: str) -> Callable[[dict[str, Any]], None]:
    return lambda cert: cert.pop(key)


def _wide_lyapunov(cert: dict[str, Any]) -> None:
    width = 100  # the stub server accepts 64 hidden neurons
    cert["lyapunov"]["layers"] = [{"weight": [[1.0]] * width}, {"weight": [[1.0] * width]}]


def _big_interval(cert: dict[str, Any]) -> None:
    """Every entry under the magnitude cap, but V's first layer reaches 1e16 over the region."""
    cert["lyapunov"]["layers"][0]["weight"] = [[1e12], [-1e12]]
    cert["region"] = {"lower": [-1e4], "upper": [1e4]}


def _deep_metadata(cert: dict[str, Any]) -> None:
    nested: Any = 1
    for _ in range(500):  # valid JSON, but pydantic's dump and pickle give up at this depth
        nested = {"a": nested}
    cert["metadata"] = nested


# (case id, edit of a valid certificate, expected status, expected field (prefix))
SCHEMA_CASES = [
    ("missing-field", _drop("lyapunov"), 422, "lyapunov"),
    ("missing-eps1", _drop("eps1"), 422, "eps1"),  # issue 14 item 7: the margins are the user's to state
    ("missing-eps2", _drop("eps2"), 422, "eps2"),
    ("unknown-field", _set(["bogus"], 1), 422, "bogus"),
    ("wrong-type", _set(["region", "lower"], "abc"), 422, "region.lower"),
    ("bad-format", _set(["format"], "lyapcert/v2"), 422, "format"),
    ("bad-kind", _set(["system", "kind"], "quadrotor"), 422, "system"),
    ("eps2-range", _set(["eps2"], 1.5), 422, "eps2"),
    ("nan-weight", _set(["lyapunov", "layers", 0, "weight", 0, 0], float("nan")), 422,
     "lyapunov.layers[0].weight[0][0]"),
    ("inf-matrix", _set(["system", "A", 0, 0], float("inf")), 422, "system.A[0][0]"),
    ("ragged-weight", _set(["lyapunov", "layers", 0, "weight"], [[1.0], [1.0, 2.0]]), 422,
     "lyapunov.layers[0].weight"),
    ("mismatched-chain", _set(["lyapunov", "layers", 1, "weight"], [[1.0, 1.0, 1.0]]), 422,
     "lyapunov.layers[1].weight"),
    ("mismatched-state", _set(["lyapunov", "layers", 0, "weight"], [[1.0, 0.0], [-1.0, 0.0]]), 422,
     "lyapunov.layers[0].weight"),
    ("region-dims", _set(["region", "upper"], [1.0, 1.0]), 422, "region"),
    ("empty-box", _set(["region", "upper"], [-1.0]), 422, "region"),
    ("bad-condition", _set(["conditions"], ["stability"]), 422, "conditions[0]"),
    ("repeated-condition", _set(["conditions"], ["decrease", "decrease"]), 422, "conditions"),
    ("bad-mode", _set(["mode"], "fastest"), 422, "mode"),
    ("negative-time", _set(["time_limit_s"], -1), 422, "time_limit_s"),
    ("time-over-cap", _set(["time_limit_s"], 3600), 422, "time_limit_s"),
    ("nan-time", _set(["time_limit_s"], float("nan")), 422, "time_limit_s"),
    ("network-too-big", _wide_lyapunov, 422, "lyapunov.layers"),
    ("deep-metadata", _deep_metadata, 422, "metadata.a.a"),
    # issue 11 item 4: finite but unsolvable magnitudes are the certificate's error, naming field and limit
    ("huge-region", _set(["region", "upper"], [1e15]), 422, "region.upper[0]"),
    ("huge-weight", _set(["lyapunov", "layers", 1, "weight", 0, 1], 1e25), 422, "lyapunov.layers[1].weight[0][1]"),
    ("huge-matrix", _set(["system", "A", 0, 0], 1e308), 422, "system.A[0][0]"),
    ("huge-bias", _set(["controller", "layers", 0, "bias"], [-2e13]), 422, "controller.layers[0].bias[0]"),
    ("huge-interval", _big_interval, 422, "lyapunov.layers[0]"),
    # issue 11 item 8: strict types, no coercion of strings or booleans to numbers
    ("string-time", _set(["time_limit_s"], "5"), 422, "time_limit_s"),
    ("bool-time", _set(["time_limit_s"], True), 422, "time_limit_s"),
    ("string-weight", _set(["lyapunov", "layers", 0, "weight", 0, 0], "1.0"), 422, "lyapunov.layers[0].weight[0][0]"),
    ("bool-eps", _set(["eps1"], True), 422, "eps1"),
]


@pytest.fixture(scope="module")
def http(stub_url: str) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=stub_url, timeout=30.0) as client:
        yield client


def _assert_error(response: httpx.Response, status: int, field: str | None = None) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith("application/json")
    body = response.json()
    assert isinstance(body["detail"], str) and body["detail"]
    if field is not None:
        fields = [e["field"] for e in body["errors"]]
        assert any(f.startswith(field) for f in fields), (field, body)
    return body


@pytest.mark.slow
@pytest.mark.parametrize("endpoint", ENDPOINTS)
@pytest.mark.parametrize(("case", "edit", "status", "field"), SCHEMA_CASES, ids=[c[0] for c in SCHEMA_CASES])
def test_schema_violations_name_the_field(http, make_cert, endpoint, case, edit, status, field):
    cert = make_cert()
    edit(cert)
    # allow_nan: NaN/Infinity literals reach the server, which must name the field holding them
    response = http.post(endpoint, content=json.dumps(cert, allow_nan=True),
                         headers={"content-type": "application/json"})
    _assert_error(response, status, field)


@pytest.mark.parametrize("endpoint", ENDPOINTS)
@pytest.mark.parametrize(
    ("body", "status"),
    [(b"{not json", 400), (b"", 400), (b"\xff\xfe", 400), (b"[1, 2]", 422), (b'"text"', 422),
     (b"[" * 100_000 + b"]" * 100_000, 413), (b"[" * 20_000 + b"]" * 20_000, 400)],
    ids=["malformed", "empty", "not-utf8", "array", "string", "too-big-nested", "deep-nesting"],
)
def test_malformed_bodies(http, endpoint, body, status):
    _assert_error(http.post(endpoint, content=body, headers={"content-type": "application/json"}), status)


@pytest.mark.parametrize("endpoint", ENDPOINTS)
def test_oversized_body_with_content_length(http, make_cert, endpoint):
    cert = make_cert(metadata={"padding": "x" * 100_000})
    body = _assert_error(http.post(endpoint, json=cert), 413)
    assert "limit" in body["detail"]


@pytest.mark.parametrize("endpoint", ENDPOINTS)
def test_oversized_streamed_body(http, endpoint):
    def chunks() -> Iterator[bytes]:
        yield b'{"metadata": {"padding": "'
        for _ in range(200):
            yield b"x" * 1024
        yield b'"}}'

    _assert_error(http.post(endpoint, content=chunks(), headers={"content-type": "application/json"}), 413)


def test_magnitude_error_names_the_limit(http, make_cert):
    cert = make_cert()
    cert["region"]["upper"] = [1e15]
    body = _assert_error(http.post("/verify", json=cert), 422, "region.upper[0]")
    assert "1e+12" in json.dumps(body)


@pytest.mark.parametrize("endpoint", ENDPOINTS)
@pytest.mark.parametrize("where", ["metadata", "weight"])
def test_integer_literal_over_python_limit(http, make_cert, endpoint, where):
    """issue 11 item 5: 5000 digits exceed Python's int conversion limit (4300): a 400, not a 500."""
    cert = make_cert(metadata={"big": 0})
    text = json.dumps(cert)
    if where == "metadata":
        text = text.replace('"big": 0', '"big": ' + "9" * 5000)
    else:
        text = text.replace('"weight": [[1.0], [-1.0]]', '"weight": [[' + "1" * 5000 + '], [-1.0]]')
    body = _assert_error(http.post(endpoint, content=text, headers={"content-type": "application/json"}), 400)
    assert "4300 digits" in body["detail"]


@pytest.mark.parametrize("endpoint", ENDPOINTS)
@pytest.mark.parametrize(
    "content_type", ["text/plain", "application/x-www-form-urlencoded", "multipart/form-data; boundary=x", None]
)
def test_only_json_bodies(http, make_cert, endpoint, content_type):
    """issue 11 item 8: a cross-site form or text POST (no CORS preflight) must not start a solve."""
    headers = {} if content_type is None else {"content-type": content_type}
    response = http.post(endpoint, content=json.dumps(make_cert()), headers=headers)
    _assert_error(response, 415, "content-type")
    ok = http.post(endpoint, content=json.dumps(make_cert()),
                   headers={"content-type": "application/json; charset=utf-8"})
    assert ok.status_code in (200, 202), ok.text


def test_unknown_and_malformed_job_ids(http):
    _assert_error(http.get("/jobs/" + "0" * 32), 404, "job_id")
    _assert_error(http.delete("/jobs/" + "0" * 32), 404, "job_id")
    _assert_error(http.get("/jobs/not-a-job-id"), 404, "job_id")  # malformed is unknown too (issue 14)
    _assert_error(http.delete("/jobs/not-a-job-id"), 404, "job_id")


def test_unknown_route_and_method(http):
    _assert_error(http.get("/nowhere"), 404)
    _assert_error(http.get("/verify"), 405)


def test_server_is_healthy_after_bad_input(http):
    health = http.get("/health").json()
    assert health["ready"] == health["workers"] and health["busy"] == 0 and health["queued"] == 0


@pytest.mark.slow
def test_the_cli_has_the_same_magnitude_limit(make_cert, tmp_path):
    """Issue 11 item 4: the limit lives in the certificate model, so ``python -m verifier`` has it too."""
    cert = make_cert()
    cert["lyapunov"]["layers"][1]["weight"][0][1] = 1e25
    path = tmp_path / "cert.json"
    path.write_text(json.dumps(cert))
    done = subprocess.run([sys.executable, "-m", "verifier", "verify", "--quiet", str(path)], cwd=REPO_ROOT,
                          capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 2, done.stdout + done.stderr
    assert "lyapunov.layers[1].weight[0][1]" in done.stderr and "1e+12" in done.stderr
    assert "Traceback" not in done.stderr
