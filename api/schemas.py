"""Request and response bodies, apart from the domain types, and the parsing of a request body.

A ``/verify`` or ``/jobs`` body is a ``lyapcert/v1`` certificate plus three optional keys: ``conditions``,
``mode`` and ``time_limit_s``.  ``parse_verify_body`` pops those three, validates them, hands the rest to
``verifier.certificate.parse_certificate`` and applies the server's caps, so every complaint names its
field.  ``VerifyRequest`` exists only to document the body in the OpenAPI schema.
"""

from __future__ import annotations

import json
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator
from starlette.concurrency import run_in_threadpool

from api.errors import ApiError
from api.settings import Settings
from api.store import JobRecord, JobStatus
from api.worker import TaskSpec
from verifier.certificate import (
    Certificate,
    CertificateError,
    errors_from_validation,
    parse_certificate,
)
from verifier.options import CONDITIONS, Condition, Mode
from verifier.problem import Problem
from verifier.results import VerificationReport

OPTION_KEYS = ("conditions", "mode", "time_limit_s")


class VerifyParams(BaseModel):
    """The request's options (the keys a body may carry beside the certificate's)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    conditions: list[Condition] | None = Field(
        None, min_length=1, max_length=2, description="conditions to check (default both)"
    )
    mode: Mode = Field("prove", description="prove: stop at a proof or first counterexample; worst: the max")
    time_limit_s: float | None = Field(
        None, gt=0, description="seconds per condition (default and cap: server settings)"
    )

    @field_validator("conditions")
    @classmethod
    def _distinct(cls, v: list[Condition] | None) -> list[Condition] | None:
        if v is not None and len(set(v)) != len(v):
            raise ValueError("conditions must not repeat")
        return v


class VerifyRequest(Certificate):
    """A ``lyapcert/v1`` certificate with the optional options of ``VerifyParams`` (documentation only)."""

    conditions: list[Condition] | None = Field(None, min_length=1, max_length=2)
    mode: Mode = "prove"
    time_limit_s: float | None = Field(None, gt=0)


def hidden_neurons(cert: Certificate) -> tuple[int, int]:
    """Hidden (activated) neurons of V and of the controller, the latter once per copy in the loop
    (N copies for an N-vehicle platoon)."""
    return Problem.from_certificate(cert).hidden_neurons()


def decode_json(raw: bytes) -> Any:
    """Decode a body; raises ``ApiError(400)`` on anything that is not JSON.  NaN/Infinity decode to
    floats here so that validation can name the field that holds them."""
    if not raw.strip():
        raise ApiError(400, "the request body is empty; send a lyapcert/v1 certificate as JSON")
    try:
        return json.loads(raw)
    except UnicodeDecodeError:
        raise ApiError(400, "the request body is not UTF-8 text") from None
    except json.JSONDecodeError as exc:
        raise ApiError(
            400,
            "the request body is not valid JSON",
            [("", f"{exc.msg} (line {exc.lineno}, column {exc.colno})")],
        ) from None
    except RecursionError:
        raise ApiError(400, "the request body is nested too deeply") from None


INLINE_PARSE_BYTES = 64 * 1024
"""Bodies up to this size are validated on the event loop (well under a millisecond); larger ones in the
thread pool, so a multi-megabyte certificate never stalls ``/health``."""


async def parse_verify_request(raw: bytes, settings: Settings) -> TaskSpec:
    """``parse_verify_body``, off the event loop for large bodies."""
    if len(raw) <= INLINE_PARSE_BYTES:
        return parse_verify_body(raw, settings)
    return await run_in_threadpool(parse_verify_body, raw, settings)


MAX_DEPTH = 64
"""JSON nesting allowed in a body (a certificate needs about 6 levels; the rest is for ``metadata``)."""


def too_deep(data: Any, limit: int = MAX_DEPTH) -> str | None:
    """The path of the first value nested deeper than ``limit`` levels, or None (iterative: no
    recursion, whatever the depth)."""
    stack: list[tuple[Any, str, int]] = [(data, "", 0)]
    while stack:
        value, path, depth = stack.pop()
        if isinstance(value, dict | list):
            if depth >= limit:
                return path
            items = value.items() if isinstance(value, dict) else enumerate(value)
            for key, child in items:
                child_path = f"{path}[{key}]" if isinstance(key, int) else (f"{path}.{key}" if path else str(key))
                stack.append((child, child_path, depth + 1))
    return None


def parse_verify_body(raw: bytes, settings: Settings) -> TaskSpec:
    """Validate a ``/verify`` or ``/jobs`` body into a ``TaskSpec``; raises ``ApiError`` (400/422)."""
    data = decode_json(raw)
    if not isinstance(data, dict):
        raise ApiError(422, "the body must be a JSON object (a lyapcert/v1 certificate)",
                       [("", f"expected an object, got {type(data).__name__}")])
    deep = too_deep(data)
    if deep is not None:
        raise ApiError(422, "the body is nested too deeply", [(deep, f"nests deeper than {MAX_DEPTH} levels")])
    body = dict(data)
    options = {key: body.pop(key) for key in OPTION_KEYS if key in body}
    errors: list[tuple[str, str]] = []
    params = None
    try:
        params = VerifyParams.model_validate(options)
    except ValidationError as exc:
        errors += errors_from_validation(exc)
    cert = None
    try:
        cert = parse_certificate(body)
    except CertificateError as exc:
        errors += exc.errors
    except RecursionError:
        errors.append(("", "the document is nested too deeply"))
    if errors or params is None or cert is None:
        raise ApiError(422, "the body is not a valid verification request", errors)

    if params.time_limit_s is not None and params.time_limit_s > settings.max_time_limit_s:
        errors.append(("time_limit_s", f"{params.time_limit_s:g} s exceeds this server's cap of "
                                       f"{settings.max_time_limit_s:g} s"))
    lyap, ctrl = hidden_neurons(cert)
    if lyap + ctrl > settings.max_neurons:
        field = "lyapunov.layers" if lyap >= ctrl else "controller.layers"
        errors.append((field, f"the networks have {lyap + ctrl} hidden neurons (V: {lyap}, controller: "
                              f"{ctrl}); this server accepts at most {settings.max_neurons}"))
    if errors:
        raise ApiError(422, "the request exceeds this server's limits", errors)
    wanted = params.conditions or list(CONDITIONS)
    limit = params.time_limit_s if params.time_limit_s is not None else settings.time_limit_default_s
    return TaskSpec(
        certificate=cert.model_dump(mode="json"),
        conditions=tuple(c for c in CONDITIONS if c in wanted),
        mode=params.mode,
        time_limit_s=limit,
        ray_address=settings.ray_address,
    )


def spec_to_json(spec: TaskSpec) -> dict[str, Any]:
    """A ``TaskSpec`` as JSON data (stored with the job, so a restarted server can run it again)."""
    return {
        "certificate": spec.certificate,
        "conditions": list(spec.conditions),
        "mode": spec.mode,
        "time_limit_s": spec.time_limit_s,
        "ray_address": spec.ray_address,
    }


def spec_from_json(data: dict[str, Any]) -> TaskSpec:
    return TaskSpec(
        certificate=data["certificate"],
        conditions=tuple(data["conditions"]),
        mode=data["mode"],
        time_limit_s=float(data["time_limit_s"]),
        ray_address=data.get("ray_address"),
    )


# -- responses ----------------------------------------------------------------------------------------


class JobProgress(BaseModel):
    """The latest progress report of a running job (V units; seconds since the condition started)."""

    condition: Condition
    elapsed_s: float
    best_bound: float | None = Field(None, description="best proven upper bound on the violation so far")
    best_violation: float | None = Field(None, description="largest violation found so far (> 0: violated)")
    nodes: int = 0


class JobError(BaseModel):
    """Why a job failed: ``code`` is one of invalid, unavailable, internal, crashed, deadline, shutdown,
    interrupted."""

    code: str
    message: str
    errors: list[dict[str, str]] = Field(default_factory=list)


class JobView(BaseModel):
    """A job as ``GET /jobs/{id}`` shows it.  Times are Unix seconds; ``elapsed_s`` counts from the start
    of the current (or last) attempt."""

    id: str
    status: JobStatus
    created_at: float
    started_at: float | None = None
    finished_at: float | None = None
    elapsed_s: float | None = None
    attempts: int = 0
    conditions: list[Condition]
    mode: Mode
    time_limit_s: float
    progress: JobProgress | None = None
    result: VerificationReport | None = Field(None, description="the verification report, once done")
    error: JobError | None = None

    @classmethod
    def from_record(cls, record: JobRecord, now: float) -> JobView:
        elapsed = None
        if record.started_at is not None:
            elapsed = (record.finished_at or now) - record.started_at
        error = None
        if record.error is not None:
            error = JobError(
                code=record.error["code"],
                message=record.error["message"],
                errors=[{"field": f, "message": m} for f, m in record.error.get("errors", [])],
            )
        return cls(
            id=record.id,
            status=record.status,
            created_at=record.created_at,
            started_at=record.started_at,
            finished_at=record.finished_at,
            elapsed_s=elapsed,
            attempts=record.attempts,
            conditions=record.request["conditions"],
            mode=record.request["mode"],
            time_limit_s=record.request["time_limit_s"],
            progress=record.progress,
            result=record.result,
            error=error,
        )


class Health(BaseModel):
    """``GET /health``: the pool's state (``ready`` workers are started; ``busy`` are solving)."""

    status: Literal["ok"] = "ok"
    workers: int
    ready: int
    busy: int
    queued: int
    queue_size: int
    worker_pids: list[int]
    verifier: str
    jobs: dict[str, int]
