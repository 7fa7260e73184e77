"""One row of the job store's ``jobs`` table, decoded: ``JobRecord``, its statuses, and how a row that
does not decode reads (a ``failed`` job with code ``damaged``: ``JobRecord.damaged``).

Times are Unix seconds (float).  Status moves only forward, ``queued -> running -> done | failed |
cancelled`` (and ``running -> queued`` when a restarted server re-queues an interrupted job); the store
(``api.jobs.store``) makes each transition.
"""

from __future__ import annotations

import json
import sqlite3
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

from verifier.kinds import CHECKS

JobStatus = Literal["queued", "running", "done", "failed", "cancelled"]
STATUSES: tuple[JobStatus, ...] = typing.get_args(JobStatus)
FINISHED: tuple[JobStatus, ...] = ("done", "failed", "cancelled")


class DamagedRowError(ValueError):
    """A row of ``jobs`` that does not decode (invalid JSON, an unknown status or mode, a wrong type)."""


@dataclass(frozen=True)
class JobRecord:
    """One row of ``jobs``, decoded (without the certificate: see ``JobStore.spec``).  ``error`` is
    ``{"code", "message", "errors"}``; ``spec_bytes`` is the size of the stored certificate."""

    id: str
    status: JobStatus
    conditions: list[str]
    mode: str
    time_limit_s: float
    neurons: int
    ray_address: str | None
    strategy: str
    spec_bytes: int
    created_at: float
    started_at: float | None
    finished_at: float | None
    attempts: int
    progress: dict[str, Any] | None
    result: dict[str, Any] | None
    error: dict[str, Any] | None

    @classmethod
    def from_row(cls, row: sqlite3.Row) -> JobRecord:
        """Decode a row; raises ``DamagedRowError`` naming the column that does not decode."""
        column = "status"
        try:
            if row["status"] not in STATUSES:
                raise ValueError(f"unknown status {row['status']!r}")
            column = "conditions"
            conditions = json.loads(row["conditions"])
            if not isinstance(conditions, list) or not set(conditions) <= set(CHECKS):
                raise ValueError(f"not a list of conditions: {conditions!r}")
            column = "mode"
            if row["mode"] not in ("prove", "worst"):
                raise ValueError(f"unknown mode {row['mode']!r}")
            decoded: dict[str, Any] = {}
            for column in ("progress", "result", "error"):
                text = row[column]
                decoded[column] = None if text is None else json.loads(text)
                if decoded[column] is not None and not isinstance(decoded[column], dict):
                    raise ValueError("not a JSON object")
            column = "error"
            error = decoded["error"]
            if error is not None and not {"code", "message"} <= set(error):
                raise ValueError("no code or message")
            column = "times"
            times = [row[k] for k in ("time_limit_s", "created_at")]
            times += [row[k] for k in ("started_at", "finished_at") if row[k] is not None]
            if not all(isinstance(t, int | float) for t in times):
                raise ValueError("not a number")
        except (ValueError, TypeError) as exc:
            raise DamagedRowError(f"job {row['id']}: column {column}: {exc}") from None
        return cls(
            id=row["id"],
            status=row["status"],
            conditions=conditions,
            mode=row["mode"],
            time_limit_s=float(row["time_limit_s"]),
            neurons=row["neurons"],
            ray_address=row["ray_address"],
            strategy=row["strategy"],
            spec_bytes=row["spec_bytes"],
            created_at=float(row["created_at"]),
            started_at=row["started_at"],
            finished_at=row["finished_at"],
            attempts=row["attempts"],
            progress=decoded["progress"],
            result=decoded["result"],
            error=decoded["error"],
        )

    @classmethod
    def damaged(cls, row: sqlite3.Row | Mapping[str, Any], reason: str, path: str) -> JobRecord:
        """A row that does not decode (or a record that does not make a valid view), shown as a ``failed``
        job (code ``damaged``) with the reason."""
        def number(key: str) -> float | None:
            value = row[key]
            return float(value) if isinstance(value, int | float) else None

        message = f"this job's row in the job store {path} is damaged ({reason}); its result cannot be read"
        return cls(
            id=row["id"], status="failed", conditions=[], mode="prove", time_limit_s=number("time_limit_s") or 0.0,
            neurons=0, ray_address=None, strategy="auto", spec_bytes=0, created_at=number("created_at") or 0.0,
            started_at=number("started_at"), finished_at=number("finished_at"), attempts=0, progress=None,
            result=None, error={"code": "damaged", "message": message, "errors": []},
        )
