"""Typed service settings, read from ``LYAPCERT_API_*`` environment variables and overridden by flags.

Every field ``name`` has the environment variable ``LYAPCERT_API_<NAME>`` and the flag ``--<name>`` (with
dashes), e.g. ``max_time_limit_s`` is ``LYAPCERT_API_MAX_TIME_LIMIT_S`` and ``--max-time-limit-s``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, SecretStr, model_validator

ENV_PREFIX = "LYAPCERT_API_"


class Settings(BaseModel):
    """How the service runs.  Units: seconds (``_s``), bytes (``_bytes``), neurons."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    host: str = Field("127.0.0.1", description="interface to listen on")
    port: int = Field(8000, ge=0, le=65535, description="TCP port; 0 picks a free one")
    workers: int = Field(2, ge=1, le=256, description="worker processes (concurrent solves)")
    queue_size: int = Field(
        32, ge=0, description="solves that may wait for a free worker; beyond this requests get 503"
    )
    max_time_limit_s: float = Field(300.0, gt=0, description="cap on time_limit_s (per condition)")
    default_time_limit_s: float | None = Field(
        None, gt=0, description="time_limit_s when a request gives none (default: max_time_limit_s)"
    )
    max_neurons: int = Field(
        4096, ge=1, description="cap on hidden neurons of V plus the controller (once per platoon vehicle)"
    )
    max_body_bytes: int = Field(4_000_000, ge=1024, description="cap on a request body; larger gets 413")
    token: SecretStr | None = Field(None, description="bearer token required on /verify and /jobs if set")
    db_path: Path = Field(Path("lyapcert-jobs.sqlite3"), description="SQLite file holding jobs and results")
    result_ttl_s: float = Field(86400.0, gt=0, description="finished jobs are deleted this long after they finish")
    max_store_bytes: int = Field(
        256 * 1024 * 1024, ge=1024 * 1024,
        description="past this size of the job store, the oldest finished jobs are deleted (space given back)",
    )
    max_attempts: int = Field(
        2, ge=1, description="times a job may start; a job interrupted on its last attempt is failed"
    )
    deadline_grace_s: float = Field(
        30.0, gt=0, description="a solve is killed after time_limit_s x (conditions + 1) plus this"
    )
    max_connections: int = Field(
        256, ge=1, description="concurrent HTTP connections and requests before uvicorn answers 503"
    )
    header_timeout_s: float = Field(
        10.0, gt=0, description="a connection that has not sent a whole request head within this is closed"
    )
    keep_alive_s: float = Field(5.0, gt=0, description="an idle keep-alive connection is closed after this")
    verify_target: str = Field(
        "verifier.verify:verify_certificate",
        pattern=r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$",
        description="module:function run in the workers (tests point it at api.testing:stub_verify)",
    )
    ray_address: str | None = Field(
        None, description="run each solve's sub-problems on this Ray cluster ('local', 'auto' or ray://host:port)"
    )
    log_level: Literal["debug", "info", "warning", "error"] = "info"
    access_log: bool = True

    @model_validator(mode="after")
    def _default_within_cap(self) -> Settings:
        if self.default_time_limit_s is not None and self.default_time_limit_s > self.max_time_limit_s:
            raise ValueError(
                f"default_time_limit_s ({self.default_time_limit_s}) exceeds max_time_limit_s "
                f"({self.max_time_limit_s})"
            )
        return self

    @property
    def time_limit_default_s(self) -> float:
        """The time limit (s, per condition) used when a request names none."""
        return self.default_time_limit_s if self.default_time_limit_s is not None else self.max_time_limit_s

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None, **overrides: Any) -> Settings:
        """Settings from ``LYAPCERT_API_*`` variables of ``environ`` (default ``os.environ``), then
        ``overrides`` (e.g. parsed flags) on top.  An empty variable means "unset" (the default)."""
        environ = os.environ if environ is None else environ
        values: dict[str, Any] = {}
        for name in cls.model_fields:
            raw = environ.get(env_name(name))
            if raw is not None and raw.strip() != "":
                values[name] = raw.strip()
        values.update({k: v for k, v in overrides.items() if v is not None})
        return cls.model_validate(values)


def env_name(field: str) -> str:
    """The environment variable of a settings field: ``LYAPCERT_API_<FIELD>``."""
    return ENV_PREFIX + field.upper()


def env_value(value: Any) -> str:
    """A settings value as its environment-variable text (booleans as ``true``/``false``)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, SecretStr):
        return value.get_secret_value()
    return "" if value is None else str(value)
