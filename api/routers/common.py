"""What the routers share: the documented request body, error responses and the pool-full answer."""

from __future__ import annotations

from typing import Any

from fastapi import Request

from api.web.errors import ApiError, ErrorBody
from api.workers.pool import PoolClosedError, PoolFullError, WorkerPool

RETRY_AFTER_S = 2

EXAMPLE_BODY: dict[str, Any] = {
    "format": "lyapcert/v1",
    "system": {"kind": "linear", "A": [[0.5]], "B": [[0.0]]},
    "lyapunov": {
        "activation": {"kind": "leaky_relu", "negative_slope": 0.5},
        "layers": [{"weight": [[1.0], [-1.0]]}, {"weight": [[2.0, 2.0]]}],
    },
    "controller": {"layers": [{"weight": [[0.0]]}]},
    "region": {"lower": [-1.0], "upper": [1.0]},
    "eps1": 0.01,
    "eps2": 0.01,
    "conditions": ["positivity", "decrease"],
    "mode": "prove",
    "time_limit_s": 1.0,
}
"""x+ = 0.5 x, V(x) = |x| (a leaky-ReLU network): verified."""

VERIFY_BODY: dict[str, Any] = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {
                "schema": {"$ref": "#/components/schemas/VerifyRequest"},
                "example": EXAMPLE_BODY,
            }
        },
    }
}
"""``openapi_extra`` for routes that read a ``VerifyRequest`` body themselves (so errors name fields)."""


def error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    descriptions = {
        400: "malformed request: the body is not JSON, or the Content-Length header is not a number",
        401: "missing or wrong bearer token",
        404: "no such job (or it expired)",
        409: "the job has already finished",
        413: "the body is larger than the server's limit",
        415: "the body is not sent as `Content-Type: application/json`",
        422: "the body is not a valid request; `errors` names the fields",
        500: "the verifier failed on this input (a bug: please report it with the certificate)",
        503: "every worker is busy and the queue is full; retry after `Retry-After` seconds",
    }
    return {code: {"model": ErrorBody, "description": descriptions[code]} for code in codes}


def over_capacity(exc: PoolFullError) -> ApiError:
    return ApiError(503, f"over capacity: {exc}", headers={"Retry-After": str(RETRY_AFTER_S)})


def capacity_error(exc: PoolFullError | PoolClosedError) -> ApiError:
    if isinstance(exc, PoolClosedError):
        return ApiError(503, "the server is shutting down", headers={"Retry-After": str(RETRY_AFTER_S)})
    return over_capacity(exc)


async def _discard_body(request: Request) -> None:
    async for _ in request.stream():  # read and drop, chunk by chunk: nothing is kept or parsed
        pass


async def read_json_body(request: Request, pool: WorkerPool) -> bytes:
    """The raw body of a ``/verify`` or ``/jobs`` request, after the checks that need no parsing: 415
    unless it is sent as ``application/json`` (so a plain cross-site form or text POST cannot start a
    solve), and 503 when the pool has no room; the body is then discarded unread."""
    media_type = request.headers.get("content-type", "").split(";", 1)[0].strip().lower()
    if media_type != "application/json":
        await _discard_body(request)
        raise ApiError(415, f"send the body as Content-Type: application/json (got {media_type or 'none'!r})",
                       [("content-type", "must be application/json")])
    try:
        pool.check_room()
    except (PoolFullError, PoolClosedError) as exc:
        await _discard_body(request)
        raise capacity_error(exc) from None
    return await request.body()
