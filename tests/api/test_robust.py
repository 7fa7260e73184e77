"""The service takes the robust claim (issue 30) as the CLI does: the platoon's leader bound and headway in,
the robust conditions and the guarantee out (``api/`` passes the certificate and the report through)."""

from __future__ import annotations

import json
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]


def test_robust_certificate_and_its_guarantee(real_url, client):
    cert = json.loads((REPO_ROOT / "checkpoints" / "robust_n1.json").read_text())
    cert["system"] |= {"headway": 3.0, "min_gap": 0.25}
    response = client.post(f"{real_url}/verify", json=cert | {"time_limit_s": 20})
    assert response.status_code == 200, response.text
    report = response.json()
    assert report["verified"] is True
    assert {"robust_invariance", "robust_level"} <= set(report["conditions"])
    g = report["guarantee"]
    assert g["leader_accel_max"] == 1.0 and g["headway_m"] == 3.0 and g["required_gap_m"] == 0.25
    assert g["start_scale"] == report["region_of_attraction"]["start_scale"] > 0.4
    assert 0.25 < g["min_gap_m"] < 3.0 and g["collision_free"] is True
    assert any("|a_0(k)| <= 1 m/s^2" in a for a in g["assumptions"])


def test_bad_leader_bound_names_the_field(real_url, client):
    cert = json.loads((REPO_ROOT / "checkpoints" / "robust_n1.json").read_text())
    cert["system"]["leader_accel_max"] = -1.0
    response = client.post(f"{real_url}/verify", json=cert)
    assert response.status_code == 422, response.text
    assert "system.leader_accel_max" in response.text


def test_compositional_robust_claim_and_its_ceiling(real_url, client):
    """A separable certificate under the leader's motion (verifier.strategies.compositional.robust): the robust
    conditions
    and the physics ceiling (guarantee.leader_ceiling) come back as the CLI's --json gives them."""
    from verifier.model.certificate_io import certificate_to_json
    from verifier.model.known_cases import separable_case

    cert = json.loads(certificate_to_json(separable_case(2).certificate))
    cert["system"]["leader_accel_max"] = 1e-4
    response = client.post(f"{real_url}/verify", json=cert | {"time_limit_s": 20})
    assert response.status_code == 200, response.text
    report = response.json()
    assert report["strategy"] == "compositional" and report["verified"] is True, report["conditions"]
    assert report["conditions"]["robust_level"]["status"] == "verified"
    ceiling = report["guarantee"]["leader_ceiling"]
    assert abs(ceiling["spacing_gain"][0] - 1.0 / 1.2) < 1e-9  # G_1 = 1 / k_p (real poles)
    assert ceiling["ceiling_accel_max"] > 1e-4


def test_monolithic_strategy_under_the_leader_is_refused(real_url, client):
    from verifier.model.certificate_io import certificate_to_json
    from verifier.model.known_cases import separable_case

    cert = json.loads(certificate_to_json(separable_case(2).certificate))
    cert["system"]["leader_accel_max"] = 1e-4
    response = client.post(f"{real_url}/verify", json=cert | {"strategy": "monolithic"})
    assert response.status_code == 422, response.text
    assert "sublevel claim of an expanded V" in response.text


def _robust_set_guarantee(real_url, client, cert: dict) -> dict:
    """``cert`` posted (20 s limit): both robust-set conditions verified; its report's ``guarantee.robust_set``."""
    response = client.post(f"{real_url}/verify", json=cert | {"time_limit_s": 20})
    assert response.status_code == 200, response.text
    report = response.json()
    assert report["conditions"]["robust_set_invariance"]["status"] == "verified"
    assert report["conditions"]["robust_set_in_box"]["status"] == "verified"
    return report["guarantee"]["robust_set"]


def test_product_set_claim_and_its_guarantee(real_url, client):
    """A certificate with ``robust_set`` (verifier.claims.robust_set): the two product-set conditions and
    ``guarantee.robust_set`` come back as the CLI's --json gives them; a bad offset is a 422 naming the field."""
    from tests.verifier.test_robust_set import _certificate, _facets, _template, _thresholds

    C = _facets()
    b = 1.05 * _template(C)
    cert = json.loads(_certificate([b], C, 0.9 * _thresholds(C, b)[0], headway=5.0).model_dump_json(exclude_none=True))
    rs = _robust_set_guarantee(real_url, client, cert)
    assert rs["proven"] is True and rs["facets"] == 12 and 0.0 < rs["start_scale"] < 1.0
    cert["robust_set"]["offsets"][0][3] = 0.0
    response = client.post(f"{real_url}/verify", json=cert)
    assert response.status_code == 422, response.text
    assert "robust_set" in response.text


def test_joint_polytope_claim_and_its_guarantee(real_url, client):
    """A certificate with ``robust_set: {kind: polytope}`` (verifier.claims.robust_polytope): the two conditions and
    ``guarantee.robust_set`` (kind polytope) come back as the CLI's --json gives them; a bad offset and an unbounded
    P are 422s naming the field."""
    from tests.verifier.test_robust_polytope import GAINS, _a_star, _contractive, _doc

    k = GAINS["slow"]
    C, b = _contractive(2, k, 0.99)
    cert = _doc(C, b, 2, k, 0.9 * _a_star(C, b, 2, k), headway=5.0)
    rs = _robust_set_guarantee(real_url, client, cert)
    assert rs["kind"] == "polytope" and rs["proven"] is True and rs["facets"] == len(b)
    assert 0.0 < rs["start_scale"] < 1.0 and len(rs["spacing_min_m"]) == 2
    bad = json.loads(json.dumps(cert))
    bad["robust_set"]["offsets"][3] = 0.0
    response = client.post(f"{real_url}/verify", json=bad)
    assert response.status_code == 422, response.text
    assert "robust_set" in response.text and "every offset must be > 0" in response.text
    bad = json.loads(json.dumps(cert))
    bad["robust_set"] = {"kind": "polytope", "facets": [[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0],
                                                          [-1.0, -1.0, -1.0, 0]], "offsets": [1.0] * 5}
    response = client.post(f"{real_url}/verify", json=bad)
    assert response.status_code == 422, response.text
    assert "unbounded" in response.text


def test_ultimate_bound_comes_back_in_metres(real_url, client):
    """A claim with ``ultimate`` (verifier.claims.guarantee): robust_decrease and guarantee.ultimate come back."""
    cert = json.loads((REPO_ROOT / "checkpoints" / "robust_ultimate_n1.json").read_text())
    response = client.post(f"{real_url}/verify", json=cert | {"time_limit_s": 20})
    assert response.status_code == 200, response.text
    report = response.json()
    assert report["verified"] is True and report["conditions"]["robust_decrease"]["status"] == "verified"
    u = report["guarantee"]["ultimate"]
    assert u["proven"] is True and 0.0 < u["time_s"] < 600.0
    assert 0.8 < u["spacing_max_m"][0] < 2.0 and u["spacing_min_m"][0] < -0.8
    assert any(a.startswith("ultimately:") for a in report["guarantee"]["assumptions"])
    cert["claim"]["ultimate"]["level"] = 2.0  # above rho
    response = client.post(f"{real_url}/verify", json=cert)
    assert response.status_code == 422 and "ultimate" in response.text, response.text
