"""Request and response bodies, apart from the domain types, and the parsing of a request body.

A ``/verify`` or ``/jobs`` body is a ``lyapcert/v1`` certificate plus four optional keys: ``conditions``,
``mode``, ``time_limit_s`` and ``strategy``.  ``parse_verify_body`` pops those, validates them, hands the
rest to ``verifier.model.certificate_io.parse_certificate`` and applies the server's caps, counted from the layer
shapes of the validated models (``neuron_count``: nothing is expanded or built), so every complaint names
its field.  ``VerifyRequest`` exists only to document the body in the OpenAPI schema.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from api.jobs.job_record import JobRecord, JobStatus
from api.settings import Settings
from api.web.errors import ApiError
from api.workers.tasks import ErrorCode, TaskSpec, compress_certificate
from verifier.kinds import Check
from verifier.model.certificate import Certificate, Layer, PlatoonSystem, SeparableLyapunov
from verifier.model.certificate_io import CertificateError, errors_from_validation, parse_certificate
from verifier.model.certificate_limits import MAX_METADATA_DEPTH
from verifier.options import CONDITIONS, Condition, Mode, Strategy
from verifier.results import Progress, VerificationReport

OPTION_KEYS = ("conditions", "mode", "time_limit_s", "strategy")


class VerifyParams(BaseModel):
    """The request's options (the keys a body may carry beside the certificate's).  Strict: a number must
    be a JSON number (not ``"5"`` or ``true``)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)
    conditions: list[Condition] | None = Field(
        None, min_length=1, max_length=2, description="conditions to check (default both)"
    )
    mode: Mode = Field("prove", description="prove: stop at a proof or first counterexample; worst: the max")
    time_limit_s: float | None = Field(
        None, gt=0, description="seconds per condition (default and cap: server settings)"
    )
    strategy: Strategy = Field(
        "auto", description="separable V: compositional (pair MILPs), monolithic (V expanded into one network, "
        "the cross-check) or auto (compositional for a separable V, monolithic for a network); the CLI's --strategy"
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
    strategy: Strategy = "auto"


SUPPLY_COPIES = 2
"""Copies of the supply network h in one MILP: a pair MILP of ``verifier.strategies.compositional.milps`` holds h(y) and
h(z)."""


def _hidden(layers: list[Layer]) -> int:
    """Activated neurons of a network: the rows of every layer but the last (read from the shapes)."""
    return sum(len(layer.weight) for layer in layers[:-1])


@dataclass(frozen=True)
class NeuronCount:
    """Hidden neurons of a certificate's networks as the MILPs see them, read from the validated models'
    layer shapes (no matrix is built): ``parts`` holds ``(field, copies, per_copy)`` per network."""

    parts: tuple[tuple[str, int, int], ...]

    @property
    def total(self) -> int:
        """What ``max_neurons`` caps: the sum over the networks of copies x hidden neurons."""
        return sum(copies * each for _, copies, each in self.parts)

    @property
    def largest(self) -> str:
        """The field of the network with the most neurons (the one the 422 names)."""
        return max(self.parts, key=lambda p: p[1] * p[2])[0]

    def describe(self) -> str:
        """``lyapunov.layers: 1000 x 32, lyapunov.supply.layers: 2 x 4``: how the total divides (copies x
        hidden neurons per copy; networks without hidden neurons left out)."""
        return ", ".join(f"{field}: {copies} x {each}" for field, copies, each in self.parts if copies * each)


def neuron_count(cert: Certificate) -> NeuronCount:
    """The hidden neurons ``max_neurons`` caps, from shapes alone.  A network V counts once; a separable V
    ``sum_i c_i W(x_i)`` counts N copies of W (its expansion, which the monolithic MILPs and the slice
    counterexample search build) plus ``SUPPLY_COPIES`` copies of h (a pair MILP); the controller counts
    once per copy in the loop (N for an N-vehicle platoon, 1 for a linear system)."""
    copies = cert.system.vehicles if isinstance(cert.system, PlatoonSystem) else 1
    lyap = cert.lyapunov
    if isinstance(lyap, SeparableLyapunov):
        parts = [("lyapunov.layers", len(lyap.weights), _hidden(lyap.layers)),
                 ("lyapunov.supply.layers", SUPPLY_COPIES, _hidden(lyap.supply.layers))]
    else:
        parts = [("lyapunov.layers", 1, _hidden(lyap.layers))]
    parts.append(("controller.layers", copies, _hidden(cert.controller.layers)))
    return NeuronCount(tuple(parts))


_DIGITS = re.compile(r"\((\d+) digits\)")


def decode_json(raw: bytes) -> Any:
    """Decode a body; raises ``ApiError(400)`` on anything that is not JSON (or holds an integer literal
    longer than Python converts, 4300 digits).  NaN/Infinity decode to floats here so that validation can
    name the field that holds them."""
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
    except ValueError as exc:  # int("9" * 5000): Python's integer-string conversion limit
        found = _DIGITS.search(str(exc))
        limit = f" (at most {found.group(1)} digits)" if found else ""
        raise ApiError(400, f"the request body holds an integer literal too long to convert{limit}",
                       [("", "write large numbers in exponent notation, e.g. 1e300")]) from None
    except RecursionError:
        raise ApiError(400, "the request body is nested too deeply") from None


MAX_DEPTH = MAX_METADATA_DEPTH + 1
"""JSON nesting allowed in a body: ``metadata`` sits one level below the top and may nest
``MAX_METADATA_DEPTH`` levels (the certificate's own limit); the rest of a certificate needs about 4."""


_STRING = re.compile(rb'"[^"\\]*(?:\\.[^"\\]*)*"')
"""A JSON string literal (escapes included)."""


def nesting_depth(raw: bytes) -> int:
    """The deepest nesting of ``[`` and ``{`` in valid JSON text (string literals skipped), by a vectorised
    scan of the bytes: milliseconds for a 4 MB body where walking the decoded objects takes seconds."""
    codes = np.frombuffer(_STRING.sub(b'""', raw), dtype=np.uint8)
    step = np.zeros(codes.shape, dtype=np.int8)
    step[(codes == ord("[")) | (codes == ord("{"))] = 1
    step[(codes == ord("]")) | (codes == ord("}"))] = -1
    return int(np.cumsum(step, dtype=np.int32).max(initial=0))


def too_deep(data: Any, limit: int = MAX_DEPTH) -> str | None:
    """The path of the first value nested deeper than ``limit`` levels, or None.  Iterative (no recursion,
    whatever the depth) and linear: only containers are visited (numbers are skipped), and a path is
    kept as a link to its parent and spelt out only for the value reported."""
    Link = tuple[Any, Any] | None  # (parent link, key)
    stack: list[tuple[Any, int, Link]] = [(data, 0, None)] if isinstance(data, dict | list) else []
    while stack:
        value, depth, link = stack.pop()
        if depth >= limit:
            keys = []
            while link is not None:
                link, key = link
                keys.append(key)
            path = ""
            for key in reversed(keys):
                path = f"{path}[{key}]" if isinstance(key, int) else (f"{path}.{key}" if path else str(key))
            return path
        items = value.items() if isinstance(value, dict) else enumerate(value)
        stack.extend((child, depth + 1, (link, key)) for key, child in items if isinstance(child, (dict, list)))
    return None


def limit_errors(
    time_limit_s: float | None, neurons: int, settings: Settings, field: str = "lyapunov.layers", split: str = ""
) -> list[tuple[str, str]]:
    """What a request (or a recovered job) exceeds among the server's caps: ``time_limit_s`` (s, per
    condition; None: the default) and ``neurons``, the hidden neurons counted against ``max_neurons``
    (reported on ``field``, with ``split`` saying how they divide between the networks: ``NeuronCount``)."""
    errors: list[tuple[str, str]] = []
    if time_limit_s is not None and time_limit_s > settings.max_time_limit_s:
        errors.append(("time_limit_s", f"{time_limit_s:g} s exceeds this server's cap of "
                                       f"{settings.max_time_limit_s:g} s"))
    if neurons > settings.max_neurons:
        errors.append((field, f"the networks have {neurons} hidden neurons{split}; this server accepts at "
                              f"most {settings.max_neurons}"))
    return errors


def parse_verify_body(raw: bytes, settings: Settings) -> TaskSpec:
    """Validate a ``/verify`` or ``/jobs`` body into a ``TaskSpec``; raises ``ApiError`` (400/422)."""
    data = decode_json(raw)
    if not isinstance(data, dict):
        raise ApiError(422, "the body must be a JSON object (a lyapcert/v1 certificate)",
                       [("", f"expected an object, got {type(data).__name__}")])
    deep = too_deep(data) if nesting_depth(raw) > MAX_DEPTH else None  # the walk only to name the path
    if deep is not None:
        raise ApiError(422, "the body is nested too deeply", [(deep, f"nests deeper than {MAX_DEPTH} levels")])
    body = dict(data)
    del data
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
    del body
    if errors or params is None or cert is None:
        raise ApiError(422, "the body is not a valid verification request", errors)

    count = neuron_count(cert)  # from the shapes, before anything is built
    errors = limit_errors(params.time_limit_s, count.total, settings, count.largest, f" ({count.describe()})")
    if errors:
        raise ApiError(422, "the request exceeds this server's limits", errors)
    if params.strategy == "compositional" and not isinstance(cert.lyapunov, SeparableLyapunov):
        raise ApiError(422, "the body is not a valid verification request",
                       [("strategy", "compositional needs a separable V (lyapunov.kind: separable); this V is a "
                                     "network")])
    if (params.strategy == "monolithic" and isinstance(cert.lyapunov, SeparableLyapunov)
            and getattr(cert.system, "leader_accel_max", None)):  # verifier.verify refuses it too
        raise ApiError(422, "the body is not a valid verification request",
                       [("strategy", "monolithic on a separable V under the leader's motion (leader_accel_max) needs "
                                     "the sublevel claim of an expanded V; the compositional strategy proves the "
                                     "robust claim")])
    wanted = params.conditions or list(CONDITIONS)
    limit = params.time_limit_s if params.time_limit_s is not None else settings.time_limit_default_s
    return TaskSpec(
        certificate=compress_certificate(cert.model_dump_json().encode()),
        conditions=tuple(c for c in CONDITIONS if c in wanted),
        mode=params.mode,
        time_limit_s=limit,
        neurons=count.total,
        ray_address=settings.ray_address,
        strategy=params.strategy,
        sublevel=cert.claim is not None,
    )


# -- responses ----------------------------------------------------------------------------------------


class JobError(BaseModel):
    """Why a job failed: ``code`` is one of invalid, unavailable, internal, crashed, deadline, shutdown,
    interrupted."""

    code: ErrorCode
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
    conditions: list[Check] = Field(description="what the report will hold: the requested conditions, and "
                                    "invariance where the sublevel claim checks it with the decrease")
    mode: Mode
    time_limit_s: float
    progress: Progress | None = Field(
        None, description="the verifier's latest progress report while running (V units; s since the "
        "condition started): best_bound is proven for the whole condition, best_violation is confirmed or null"
    )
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
            conditions=record.conditions,
            mode=record.mode,
            time_limit_s=record.time_limit_s,
            progress=record.progress,
            result=record.result,
            error=error,
        )


class Health(BaseModel):
    """``GET /health``: the pool's state (``ready`` workers are live processes; ``busy`` are solving;
    ``status`` is ``degraded`` while fewer are ready than configured, e.g. just after a worker died)."""

    status: Literal["ok", "degraded"] = "ok"
    workers: int
    ready: int
    busy: int
    queued: int
    queue_size: int
    worker_pids: list[int]
    verifier: str
    jobs: dict[str, int]
