"""The two messages of issue 33 item 6: NaN names its field on the CLI as on the service; a controller whose
output count differs from B's columns names B."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import pytest

from api.settings import Settings
from api.web.errors import ApiError
from api.web.schemas import parse_verify_body
from tests.verifier.test_equilibrium import pendulum
from verifier.model.certificate_io import CertificateError, load_certificate, parse_certificate

ROOT = Path(__file__).resolve().parents[2]


def _nan_doc() -> str:
    doc = pendulum(0.0)
    doc["lyapunov"]["layers"][1]["weight"][0][2] = float("nan")
    return json.dumps(doc)  # writes the literal NaN


def test_nan_names_the_field_on_the_cli_as_the_service_does(tmp_path):
    path = tmp_path / "nan.json"
    path.write_text(_nan_doc())
    with pytest.raises(CertificateError) as info:
        load_certificate(path)
    with pytest.raises(ApiError) as api:
        parse_verify_body(_nan_doc().encode(), Settings())
    assert [f for f, _ in info.value.errors] == [f for f, _ in api.value.errors] == ["lyapunov.layers[1].weight[0][2]"]
    out = subprocess.run([sys.executable, "-m", "verifier", "verify", str(path), "--json"], capture_output=True,
                         text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 2
    assert json.loads(out.stdout)["fields"][0]["field"] == "lyapunov.layers[1].weight[0][2]"
    assert "lyapunov.layers[1].weight[0][2]: Input should be a finite number" in out.stderr


def test_a_controller_with_more_outputs_than_b_has_columns_names_b():
    doc = pendulum(0.0)
    doc["controller"]["layers"][0] = {"weight": [[-15.0, -6.0], [1.0, 1.0]]}
    doc["controller"]["output_bounds"] = None
    with pytest.raises(CertificateError) as info:
        parse_certificate(doc)
    ((field, message),) = info.value.errors
    assert field == "controller.layers[-1].weight"
    assert message == "expected rows = 1 (system.B has 1 column, one per input), got 2"
    three = copy.deepcopy(doc)
    three["system"]["B"] = [[0.0, 1.0, 0.0], [0.1, 0.0, 1.0]]
    with pytest.raises(CertificateError, match=r"system.B has 3 columns, one per input\), got 2"):
        parse_certificate(three)
