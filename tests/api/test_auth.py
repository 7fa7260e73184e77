"""With a token configured, ``/verify`` and ``/jobs`` need ``Authorization: Bearer <token>``."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest

from api.testing import serve

TOKEN = "s3cret-token"


@pytest.fixture(scope="module")
def token_url() -> Iterator[str]:
    with serve({"verify_target": "api.testing:stub_verify", "workers": 1, "token": TOKEN}) as url:
        yield url


@pytest.mark.parametrize(
    "headers",
    [{}, {"Authorization": "Bearer wrong"}, {"Authorization": f"Basic {TOKEN}"}, {"Authorization": TOKEN}],
    ids=["missing", "wrong", "wrong-scheme", "no-scheme"],
)
@pytest.mark.parametrize(
    ("method", "path"), [("POST", "/verify"), ("POST", "/jobs"), ("GET", "/jobs/" + "0" * 32),
                         ("DELETE", "/jobs/" + "0" * 32)],
)
@pytest.mark.slow
def test_requests_without_the_token_get_401(token_url, make_cert, headers, method, path):
    response = httpx.request(method, token_url + path, json=make_cert(), headers=headers, timeout=30)
    assert response.status_code == 401, response.text
    assert response.headers["www-authenticate"] == "Bearer"
    assert response.json()["errors"][0]["field"] == "authorization"


def test_requests_with_the_token_pass(token_url, make_cert, poll):
    auth = {"Authorization": f"Bearer {TOKEN}"}
    with httpx.Client(base_url=token_url, headers=auth, timeout=30) as http:
        assert http.post("/verify", json=make_cert()).json()["verified"] is True
        job_id = http.post("/jobs", json=make_cert()).json()["id"]
        poll(lambda: http.get(f"/jobs/{job_id}").json()["status"] == "done")


@pytest.mark.parametrize("path", ["/health", "/schema", "/openapi.json", "/docs"])
def test_open_endpoints_need_no_token(token_url, path):
    assert httpx.get(token_url + path, timeout=30).status_code == 200
