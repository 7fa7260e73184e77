"""``POST /verify``: verify a certificate and answer with the report (the solve runs in a worker)."""

from __future__ import annotations

import asyncio

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from api.routers.common import VERIFY_BODY, capacity_error, error_responses, read_json_body
from api.web.deps import Authorized, ParserDep, PoolDep, SettingsDep
from api.web.errors import ApiError
from api.workers.pool import PoolClosedError, PoolFullError
from api.workers.pool_task import TaskOutcome
from verifier.results import VerificationReport

router = APIRouter(tags=["verify"], dependencies=[Authorized])


def outcome_response(outcome: TaskOutcome) -> JSONResponse:
    """The HTTP answer of a finished solve: 200 with the report, or the failure as an error."""
    if outcome.status == "done":
        return JSONResponse(outcome.report)
    error = outcome.error
    if outcome.status == "cancelled" or error is None:
        raise ApiError(503, "the solve was cancelled")
    if error.code == "invalid":
        raise ApiError(422, f"the verifier rejected the certificate: {error.message}", error.errors)
    if error.code in ("unavailable", "shutdown"):
        raise ApiError(503, error.message, headers={"Retry-After": "5"})
    raise ApiError(500, f"verification failed ({error.code}): {error.message}")


@router.post(
    "/verify",
    openapi_extra=VERIFY_BODY,
    responses={
        200: {"model": VerificationReport, "description": "what `python -m verifier verify --json` prints"},
        **error_responses(400, 401, 413, 415, 422, 500, 503),
    },
)
async def verify(request: Request, settings: SettingsDep, pool: PoolDep, parser: ParserDep) -> JSONResponse:
    """Verify the certificate in the body (optionally ``conditions``, ``mode``, ``time_limit_s``,
    ``strategy``) and wait for the report; a solve that overruns its time limits answers a report too
    (``unknown``, with what was proven).  Use ``POST /jobs`` for solves that may take long."""
    spec = await parser.parse(await read_json_body(request, pool), settings)
    try:
        task = pool.submit(spec)
    except (PoolFullError, PoolClosedError) as exc:
        raise capacity_error(exc) from None
    result = asyncio.wrap_future(task.future)
    gone = asyncio.ensure_future(_disconnected(request))
    gone.add_done_callback(lambda t: t.cancelled() or t.exception())  # never an unretrieved exception
    try:
        await asyncio.wait({result, gone}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        if not result.done():  # the client went away (or this request was cancelled): free the worker
            pool.cancel(task.id)
        gone.cancel()
    if not result.done():
        raise ApiError(499, "the client closed the connection")
    return outcome_response(result.result())


async def _disconnected(request: Request) -> None:
    """Return once the client disconnects (the body has been read, so only ``http.disconnect`` is left)."""
    while (await request.receive())["type"] != "http.disconnect":
        pass
