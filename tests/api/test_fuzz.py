"""Property-based fuzzing of the OpenAPI schema (schemathesis): no request gets a 5xx, every answer
matches the documented status codes and content types.  Bounded: a few dozen examples per operation."""

from __future__ import annotations

import importlib.util
from collections.abc import Iterator

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import content_type_conformance, not_a_server_error, status_code_conformance

from api.testing import serve

TOKEN = "fuzz-token"


@pytest.fixture(scope="module")
def fuzz_url() -> Iterator[str]:
    """The real verifier when it exists (tight caps keep accidental valid certificates quick)."""
    overrides = {"workers": 2, "token": TOKEN, "max_time_limit_s": 2, "max_neurons": 32,
                 "max_body_bytes": 256 * 1024, "deadline_grace_s": 5, "access_log": False}
    if importlib.util.find_spec("verifier.verify") is None:
        overrides["verify_target"] = "api.testing:stub_verify"
    with serve(overrides) as url:
        yield url


@pytest.fixture(scope="module")
def api_schema(fuzz_url: str):
    schema = schemathesis.openapi.from_url(f"{fuzz_url}/openapi.json")
    schema.config.update(base_url=fuzz_url)
    schema.config.phases.update(phases=["examples", "fuzzing"])  # coverage: ~400 cases per operation
    return schema


schema = schemathesis.pytest.from_fixture("api_schema")


@pytest.mark.slow
@schema.parametrize()
@settings(max_examples=50, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
def test_no_server_errors(case):
    case.call_and_validate(
        headers={"Authorization": f"Bearer {TOKEN}"},
        checks=[not_a_server_error, status_code_conformance, content_type_conformance],
        timeout=30,
    )
