"""``/jobs``: long solves as jobs that can be polled (with progress) and cancelled."""

from __future__ import annotations

import dataclasses
import re
import time
from typing import Annotated, Any

from fastapi import APIRouter, Path, Request
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool

from api.jobs.job_record import JobRecord
from api.routers.common import VERIFY_BODY, capacity_error, error_responses, read_json_body
from api.web.deps import Authorized, JobsDep, ParserDep, PoolDep, SettingsDep
from api.web.errors import ApiError
from api.web.schemas import JobView
from api.workers.pool import PoolClosedError, PoolFullError
from verifier.model.certificate_io import format_location

router = APIRouter(prefix="/jobs", tags=["jobs"], dependencies=[Authorized])

JobId = Annotated[str, Path(description="the id `POST /jobs` returned (32 hex digits)")]

_JOB_ID = re.compile(r"^[0-9a-f]{32}$")


def view(record: JobRecord, store_path: str) -> dict[str, Any]:
    """The job as JSON; ``result`` is the stored report exactly as the verifier produced it.  A record
    that does not make a valid view (a hand-edited row: an unknown error code, progress of the wrong
    shape) is shown as a ``failed`` job with code ``damaged`` and the reason, never a 500."""
    try:
        data = JobView.from_record(record, time.time()).model_dump(mode="json")
    except ValidationError as exc:
        reason = "; ".join(f"{format_location(e['loc'])}: {e['msg']}" for e in exc.errors()[:3])
        record = JobRecord.damaged(dataclasses.asdict(record), f"job {record.id}: {reason}", store_path)
        data = JobView.from_record(record, time.time()).model_dump(mode="json")
    data["result"] = record.result
    return data


def _get(jobs: JobsDep, job_id: str) -> JobRecord:
    """The job; 404 for an unknown, expired or malformed id alike (an id that cannot exist is unknown)."""
    record = jobs.get(job_id) if _JOB_ID.match(job_id) else None
    if record is None:
        raise ApiError(404, f"no job {job_id} (unknown, or its result expired)", [("job_id", "not found")])
    return record


@router.post(
    "",
    status_code=202,
    openapi_extra=VERIFY_BODY,
    response_model=JobView,
    responses=error_responses(400, 401, 413, 415, 422, 503),
)
async def submit_job(
    request: Request, settings: SettingsDep, jobs: JobsDep, pool: PoolDep, parser: ParserDep
) -> JSONResponse:
    """Queue a verification (same body as ``POST /verify``); 202 with the job and its ``Location``."""
    spec = await parser.parse(await read_json_body(request, pool), settings)
    try:
        record = await run_in_threadpool(jobs.submit, spec)
    except (PoolFullError, PoolClosedError) as exc:
        raise capacity_error(exc) from None
    return JSONResponse(view(record, jobs.store.path), status_code=202, headers={"Location": f"/jobs/{record.id}"})


@router.get("/{job_id}", response_model=JobView, responses=error_responses(400, 401, 404))
def get_job(job_id: JobId, jobs: JobsDep) -> JSONResponse:
    """The job's status (queued, running, done, failed, cancelled), progress and, once done, result."""
    return JSONResponse(view(_get(jobs, job_id), jobs.store.path))


@router.delete("/{job_id}", response_model=JobView, responses=error_responses(400, 401, 404, 409))
def cancel_job(job_id: JobId, jobs: JobsDep) -> JSONResponse:
    """Cancel a queued or running job: the solve is stopped (its worker process killed and replaced)."""
    record = _get(jobs, job_id)
    if record.status != "cancelled" and not jobs.cancel(job_id):
        record = _get(jobs, job_id)
        raise ApiError(
            409, f"job {job_id} has already finished ({record.status})", [("job_id", record.status)]
        )
    return JSONResponse(view(_get(jobs, job_id), jobs.store.path))
