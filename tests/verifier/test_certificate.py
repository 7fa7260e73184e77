"""The lyapcert/v1 document: valid documents parse, every bad-input class names its field."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from verifier.model.certificate import Certificate
from verifier.model.certificate_io import (
    CertificateError,
    certificate_to_json,
    json_schema,
    load_certificate,
    parse_certificate,
)
from verifier.model.known_cases import platoon_case

SCHEMA_FILE = Path(__file__).resolve().parents[2] / "schema" / "lyapcert-v1.schema.json"


@pytest.fixture
def doc() -> dict:
    return json.loads(certificate_to_json(platoon_case(2, True).certificate))


def _fields(data) -> list[str]:
    with pytest.raises(CertificateError) as info:
        parse_certificate(data)
    return [f for f, _ in info.value.errors]


def test_valid_document_round_trips(doc):
    cert = parse_certificate(doc)
    assert cert.state_dim == 4
    assert parse_certificate(json.loads(certificate_to_json(cert))) == cert


def test_null_and_missing_bias_mean_zero(doc):
    doc["lyapunov"]["layers"][0].pop("bias")
    cert = parse_certificate(doc)
    W, b = cert.lyapunov.layers[0].arrays()
    assert b.shape == (W.shape[0],) and not b.any()


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda d: d["lyapunov"]["layers"][0]["weight"][1].pop(), "lyapunov.layers[0].weight"),
        (lambda d: d["lyapunov"]["layers"][1]["weight"][0].pop(), "lyapunov.layers[1].weight"),
        (lambda d: d["lyapunov"]["layers"][0].__setitem__("bias", [0.0]), "lyapunov.layers[0].bias"),
        (lambda d: d["controller"]["layers"][0]["weight"][0].append(1.0), "controller.layers[0].weight"),
        (lambda d: d["region"]["lower"].pop(), "region"),
        (lambda d: d["region"].__setitem__("lower", [0.5] * 4), "region"),
        (lambda d: d["region"].__setitem__("upper", list(d["region"]["lower"])), "region"),
        (lambda d: d["lyapunov"]["activation"].__setitem__("kind", "tanh"), "lyapunov.activation.kind"),
        (lambda d: d["lyapunov"]["activation"].__setitem__("negative_slope", 1.5),
         "lyapunov.activation.negative_slope"),
        (lambda d: d["system"].__setitem__("kind", "car"), "system"),
        (lambda d: d["system"].__setitem__("vehicles", 0), "system.vehicles"),
        (lambda d: d.__setitem__("eps2", 1.0), "eps2"),
        (lambda d: d.__setitem__("colour", "red"), "colour"),
        (lambda d: d["controller"]["output_bounds"].__setitem__("lower", [500.0]), "controller.output_bounds"),
        (lambda d: d["lyapunov"]["layers"][0]["weight"][0].__setitem__(0, float("nan")),
         "lyapunov.layers[0].weight[0][0]"),
        (lambda d: d["controller"]["layers"][1]["weight"][0].__setitem__(0, float("inf")),
         "controller.layers[1].weight[0][0]"),
    ],
)
def test_bad_documents_name_the_field(doc, mutate, field):
    bad = copy.deepcopy(doc)
    mutate(bad)
    fields = _fields(bad)
    assert any(f.startswith(field) for f in fields), fields


def test_region_of_wrong_dimension_is_named(doc):
    doc["region"] = {"lower": [-1.0] * 6, "upper": [1.0] * 6}
    assert _fields(doc) == ["region.lower"]


def test_lyapunov_must_be_scalar(doc):
    doc["lyapunov"]["layers"][-1]["weight"].append(doc["lyapunov"]["layers"][-1]["weight"][0])
    assert _fields(doc) == ["lyapunov.layers[-1].weight"]


def test_linear_system_shapes_checked():
    base = json.loads(certificate_to_json(platoon_case(1, True).certificate))
    base["system"] = {"kind": "linear", "A": [[1.0, 0.0], [0.0]], "B": [[0.0], [1.0]]}
    assert _fields(base)[0].startswith("system.A")


def test_wrong_format_and_non_object():
    assert _fields({"format": "lyapcert/v0"}) == ["format"]
    assert _fields([1, 2]) == [""]


def test_load_rejects_nan_literal_naming_the_field_and_bad_json(tmp_path, doc):
    doc = json.loads(json.dumps(doc))
    doc["lyapunov"]["layers"][0]["weight"][1][0] = float("nan")
    (tmp_path / "nan.json").write_text(json.dumps(doc))  # a NaN literal, as the service would get it
    with pytest.raises(CertificateError) as info:
        load_certificate(tmp_path / "nan.json")
    assert [f for f, _ in info.value.errors] == ["lyapunov.layers[0].weight[1][0]"]
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(CertificateError, match="not valid JSON"):
        load_certificate(tmp_path / "broken.json")
    with pytest.raises(CertificateError, match="cannot read"):
        load_certificate(tmp_path / "missing.json")


def test_schema_is_published_and_current():
    schema = json_schema()
    assert schema["title"] == "lyapcert/v1 certificate"
    assert {"system", "lyapunov", "controller", "region"} <= set(schema["required"])
    assert json.loads(SCHEMA_FILE.read_text()) == schema, "regenerate: python -m verifier schema > " + str(
        SCHEMA_FILE
    )


def test_model_is_immutable(doc):
    cert = Certificate.model_validate(doc)
    with pytest.raises(Exception):  # noqa: B017 - pydantic raises its own ValidationError
        cert.eps1 = 0.5  # type: ignore[misc]
