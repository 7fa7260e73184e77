"""The worked example over HTTP (issue 33 item 6): ``POST /verify`` gives the pendulum the CLI's verdict."""

from __future__ import annotations

import json

import httpx
import pytest

from tests.test_own_system import run_example


@pytest.mark.parametrize(("eps2", "verified"), [(0.01, True), (0.35, False)])
def test_the_pendulum_over_http(real_url, tmp_path, eps2, verified):
    assert run_example(tmp_path, eps2) == (0 if verified else 1)
    cert = json.loads((tmp_path / "cert_torch.json").read_text())
    r = httpx.post(f"{real_url}/verify", json=cert, timeout=60.0)
    assert r.status_code == 200, r.text
    assert r.json()["verified"] is verified
    raw = dict(cert)
    raw["controller"] = json.loads(json.dumps(cert["controller"]))
    raw["controller"]["layers"][-1]["bias"] = [0.05]  # the raw torch offset: refused, naming the controller
    r = httpx.post(f"{real_url}/verify", json=raw, timeout=60.0)
    assert r.status_code == 422 and "not an equilibrium" in r.text
