"""Dependencies as typed aliases: the settings, pool and jobs of the running app, and the bearer token.

They are ``async`` on purpose: FastAPI runs a plain ``def`` dependency in the thread pool, a thread hop
per dependency per request for what is an attribute lookup."""

from __future__ import annotations

import secrets
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from api.jobs.manager import JobManager
from api.settings import Settings
from api.web.errors import ApiError
from api.web.parsing import ParserPool
from api.workers.pool import WorkerPool

_bearer = HTTPBearer(auto_error=False, description="required when the server has a token configured")


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_pool(request: Request) -> WorkerPool:
    return request.app.state.pool


async def get_jobs(request: Request) -> JobManager:
    return request.app.state.jobs


async def get_parser(request: Request) -> ParserPool:
    return request.app.state.parser


SettingsDep = Annotated[Settings, Depends(get_settings)]
PoolDep = Annotated[WorkerPool, Depends(get_pool)]
JobsDep = Annotated[JobManager, Depends(get_jobs)]
ParserDep = Annotated[ParserPool, Depends(get_parser)]


async def require_token(
    settings: SettingsDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """401 unless the server has no token or the request carries ``Authorization: Bearer <token>``."""
    if settings.token is None:
        return
    expected = settings.token.get_secret_value().encode()
    given = b"" if credentials is None else credentials.credentials.encode()
    wrong = credentials is None or credentials.scheme.lower() != "bearer"
    if wrong or not secrets.compare_digest(given, expected):
        raise ApiError(
            401,
            "missing or wrong bearer token",
            [("authorization", "send 'Authorization: Bearer <token>'")],
            headers={"WWW-Authenticate": "Bearer"},
        )


Authorized = Depends(require_token)
"""Router-level dependency: ``APIRouter(dependencies=[Authorized])``."""
