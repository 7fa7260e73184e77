"""``POST /verify`` with a separable certificate: the service runs the compositional proof by default."""

from __future__ import annotations

import json

import pytest

from verifier.model.certificate_io import certificate_to_json
from verifier.model.known_cases import separable_case


@pytest.mark.slow
def test_separable_certificate_is_proven_compositionally(real_url, client):
    cert = json.loads(certificate_to_json(separable_case(3, "holds").certificate))
    response = client.post(f"{real_url}/verify", json=cert | {"time_limit_s": 20})
    assert response.status_code == 200, response.text
    report = response.json()
    assert report["verified"] is True and report["strategy"] == "compositional"
    pairs = [p for p in report["conditions"]["decrease"]["parts"] if p["kind"] == "pair"]
    assert [p["vehicles"] for p in pairs] == [[1], [2, 3]] and all(p["status"] == "verified" for p in pairs)
    assert report["region_of_attraction"]["decay_q"] > 0


def test_failing_separable_certificate_names_the_failing_pair(real_url, client):
    cert = json.loads(certificate_to_json(separable_case(3, "pair-fails").certificate))
    response = client.post(f"{real_url}/verify", json=cert | {"conditions": ["decrease"], "time_limit_s": 20})
    assert response.status_code == 200, response.text
    dec = response.json()["conditions"]["decrease"]
    assert dec["status"] == "unknown" and "pair vehicle" in dec["message"]
    assert any(p["status"] == "violated" and p["worst_value"] > 0 for p in dec["parts"])
