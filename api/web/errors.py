"""The one error shape of the service and the handlers that produce it.

Every 4xx/5xx answer is ``{"detail": "<summary>", "errors": [{"field": "<path>", "message": "..."}]}``,
where ``field`` is a path into the request body in the certificate's own notation
(``lyapunov.layers[0].weight[1][0]``, ``time_limit_s``), or a path/query parameter name; it is empty when
the complaint is about the whole body.
"""

from __future__ import annotations

import logging
import sqlite3
from collections.abc import Iterable, Mapping
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

from verifier.model.certificate_io import format_location

log = logging.getLogger(__name__)


class FieldError(BaseModel):
    """One complaint: which field, and what is wrong with it."""

    field: str = Field(description="path into the body (certificate notation) or a parameter name")
    message: str


class ErrorBody(BaseModel):
    """The body of every error response."""

    detail: str
    errors: list[FieldError] = Field(default_factory=list)


class ApiError(Exception):
    """Raised anywhere in a request to answer ``status`` with an ``ErrorBody``."""

    def __init__(
        self,
        status: int,
        detail: str,
        errors: Iterable[tuple[str, str]] = (),
        headers: Mapping[str, str] | None = None,
    ):
        super().__init__(detail)
        self.status, self.detail = status, detail
        self.errors = list(errors)
        self.headers = dict(headers or {})

    def __reduce__(self) -> tuple[type[ApiError], tuple[Any, ...]]:
        """Picklable with all its fields (it crosses the pipe from a parser process, ``api.web.parsing``)."""
        return ApiError, (self.status, self.detail, self.errors, self.headers)


def error_body(detail: str, errors: Iterable[tuple[str, str]] = ()) -> dict[str, Any]:
    return ErrorBody(detail=detail, errors=[FieldError(field=f, message=m) for f, m in errors]).model_dump()


def error_response(
    status: int, detail: str, errors: Iterable[tuple[str, str]] = (), headers: Mapping[str, str] | None = None
) -> JSONResponse:
    return JSONResponse(error_body(detail, errors), status_code=status, headers=dict(headers or {}))


def _param_path(loc: tuple[Any, ...]) -> str:
    return format_location(loc, skip=("body", "path", "query", "header"))


async def _api_error(_: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, ApiError)
    return error_response(exc.status, exc.detail, exc.errors, exc.headers)


async def _validation_error(_: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    errors = [(_param_path(tuple(e.get("loc", ()))), str(e.get("msg", ""))) for e in exc.errors()]
    return error_response(422, "invalid request parameters", errors)


async def _http_error(_: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
    return error_response(exc.status_code, detail, headers=exc.headers)


async def _store_error(request: Request, exc: Exception) -> JSONResponse:
    """The job store failed under a request (a file damaged while the server runs, a full disk): 503 with
    one line, naming the store, and one log line (no traceback)."""
    path = request.app.state.settings.db_path
    log.error("job store %s: %s: %s", path, type(exc).__name__, exc)
    return error_response(503, f"the job store {path} cannot be used ({exc})", headers={"Retry-After": "5"})


async def _unexpected(_: Request, exc: Exception) -> JSONResponse:
    log.exception("unhandled error", exc_info=exc)
    return error_response(500, "internal server error")


def install_error_handlers(app: FastAPI) -> None:
    """Route every error through ``ErrorBody``."""
    app.add_exception_handler(ApiError, _api_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(sqlite3.Error, _store_error)
    app.add_exception_handler(Exception, _unexpected)
