"""``GET /health``: liveness and the pool's load (never blocked by solves)."""

from __future__ import annotations

from fastapi import APIRouter
from starlette.concurrency import run_in_threadpool

from api.web.deps import JobsDep, PoolDep, SettingsDep
from api.web.schemas import Health

router = APIRouter(tags=["health"])


@router.get("/health", response_model=Health)
async def health(pool: PoolDep, jobs: JobsDep, settings: SettingsDep) -> Health:
    """The service is up; how many workers are ready and busy, how many solves wait, jobs per status."""
    counts = await run_in_threadpool(jobs.store.counts)
    return Health(**pool.stats(), verifier=settings.verify_target, jobs=counts)
