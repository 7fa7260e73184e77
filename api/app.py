"""The app factory.  The lifespan locks and opens the job store, starts the worker pool and the parser
processes, recovers unfinished jobs and applies the store's retention (age and size) every minute;
nothing happens at import time."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi

from api.jobs.manager import JobManager
from api.jobs.store import JobStore
from api.jobs.store_file import lock_store
from api.routers import docs, health, jobs, schema, verify
from api.settings import Settings
from api.web.errors import install_error_handlers
from api.web.limits import BodySizeLimit
from api.web.parsing import ParserPool
from api.web.schemas import VerifyRequest
from api.workers.pool import WorkerPool

log = logging.getLogger(__name__)

VERSION = "0.1.0"


async def _expire_periodically(manager: JobManager, every_s: float) -> None:
    while True:
        await asyncio.sleep(every_s)
        try:
            await asyncio.to_thread(manager.purge)
        except Exception:  # noqa: BLE001 - keep expiring on the next round
            log.exception("expiring results failed")


@contextlib.asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    settings: Settings = app.state.settings
    lock_store(settings.db_path)  # taken before listening by ``python -m api``; here for other launchers
    store = JobStore(settings.db_path, settings.result_ttl_s, settings.max_store_bytes)
    pool = WorkerPool(
        settings.workers, settings.queue_size, settings.verify_target, settings.deadline_grace_s
    )
    manager = JobManager(store, pool, settings)
    manager.purge()
    pool.start()
    manager.recover()
    parser = ParserPool()
    app.state.store, app.state.pool, app.state.jobs, app.state.parser = store, pool, manager, parser
    expiry = asyncio.create_task(_expire_periodically(manager, min(60.0, settings.result_ttl_s / 2)))
    log.info("serving with %d workers, verifier %s, jobs in %s", settings.workers, settings.verify_target,
             settings.db_path)
    try:
        yield
    finally:
        expiry.cancel()
        await asyncio.to_thread(parser.shutdown)
        await asyncio.to_thread(pool.shutdown)
        store.close()


def _openapi(app: FastAPI) -> dict[str, Any]:
    """FastAPI's schema plus the ``VerifyRequest`` body that the verify and jobs routes read themselves."""
    if app.openapi_schema is None:
        doc = get_openapi(
            title=app.title, version=app.version, description=app.description, routes=app.routes
        )
        body = VerifyRequest.model_json_schema(ref_template="#/components/schemas/{model}")
        schemas = doc.setdefault("components", {}).setdefault("schemas", {})
        for name, definition in body.pop("$defs", {}).items():
            schemas.setdefault(name, definition)
        schemas["VerifyRequest"] = body
        app.openapi_schema = doc
    return app.openapi_schema


def create_app(settings: Settings | None = None) -> FastAPI:
    """The service (``settings`` default: ``Settings.from_env()``)."""
    settings = settings or Settings.from_env()
    app = FastAPI(
        title="lyapcert verification service",
        version=VERSION,
        description="Verify `lyapcert/v1` certificates (neural Lyapunov functions) by MILP.",
        lifespan=lifespan,
        docs_url=None,
        redoc_url=None,
    )
    app.state.settings = settings
    install_error_handlers(app)
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_body_bytes)
    for module in (health, schema, verify, jobs):
        app.include_router(module.router)
    docs.install(app)
    app.openapi = lambda: _openapi(app)  # type: ignore[method-assign]
    return app
