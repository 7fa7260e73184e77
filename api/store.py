"""The SQLite job store: every job, its request, progress and result survive a server restart.

One table, ``jobs``; times are Unix seconds (float).  Status moves only forward,
``queued -> running -> done | failed | cancelled`` (and ``running -> queued`` when a restarted server
re-queues an interrupted job), and every transition is a conditional ``UPDATE`` so that a cancel racing
a finishing solve has exactly one winner.  Access is serialised by a lock on one connection (WAL mode).
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

JobStatus = Literal["queued", "running", "done", "failed", "cancelled"]
ACTIVE: tuple[JobStatus, ...] = ("queued", "running")
FINISHED: tuple[JobStatus, ...] = ("done", "failed", "cancelled")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    id          TEXT PRIMARY KEY,
    status      TEXT NOT NULL,
    request     TEXT NOT NULL,
    created_at  REAL NOT NULL,
    started_at  REAL,
    finished_at REAL,
    attempts    INTEGER NOT NULL DEFAULT 0,
    progress    TEXT,
    result      TEXT,
    error       TEXT
);
CREATE INDEX IF NOT EXISTS jobs_status ON jobs (status, created_at);
"""


@dataclass(frozen=True)
class JobRecord:
    """One row of ``jobs``, decoded.  ``request`` is the ``TaskSpec`` as JSON data; ``error`` is
    ``{"code", "message", "errors"}``."""

    id: str
    status: JobStatus
    request: dict[str, Any]
    created_at: float
    started_at: float | None
    finished_at: float | None
    attempts: int
    progress: dict[str, Any] | None
    result: dict[str, Any] | None
    error: dict[str, Any] | None

    @classmethod
    def from_row(cls, row: sqlite3.Row) -> JobRecord:
        def load(text: str | None) -> Any:
            return None if text is None else json.loads(text)

        return cls(
            id=row["id"],
            status=row["status"],
            request=json.loads(row["request"]),
            created_at=row["created_at"],
            started_at=row["started_at"],
            finished_at=row["finished_at"],
            attempts=row["attempts"],
            progress=load(row["progress"]),
            result=load(row["result"]),
            error=load(row["error"]),
        )


def _dump(value: Any) -> str | None:
    return None if value is None else json.dumps(value, allow_nan=False)


class JobStore:
    """Jobs in one SQLite file (``path``; ``:memory:`` for a throwaway store).  Finished jobs older than
    ``result_ttl_s`` are invisible at once and deleted by ``purge``."""

    def __init__(self, path: str | Path, result_ttl_s: float = float("inf")):
        self.result_ttl_s = result_ttl_s
        if str(path) != ":memory:":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(str(path), check_same_thread=False, isolation_level=None, timeout=30)
        self._db.row_factory = sqlite3.Row
        self._lock = threading.Lock()
        with self._lock:
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.executescript(_SCHEMA)

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def _execute(self, sql: str, params: tuple[Any, ...] = ()) -> sqlite3.Cursor:
        with self._lock:
            return self._db.execute(sql, params)

    def create(self, job_id: str, request: dict[str, Any], now: float | None = None) -> JobRecord:
        """Insert a queued job."""
        now = time.time() if now is None else now
        self._execute(
            "INSERT INTO jobs (id, status, request, created_at) VALUES (?, 'queued', ?, ?)",
            (job_id, _dump(request), now),
        )
        record = self.get(job_id)
        assert record is not None
        return record

    def get(self, job_id: str, now: float | None = None) -> JobRecord | None:
        """The job, or None when unknown or expired."""
        now = time.time() if now is None else now
        with self._lock:
            row = self._db.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
        if row is None or (row["finished_at"] is not None and row["finished_at"] < now - self.result_ttl_s):
            return None
        return JobRecord.from_row(row)

    def delete(self, job_id: str) -> None:
        self._execute("DELETE FROM jobs WHERE id = ?", (job_id,))

    def mark_running(self, job_id: str, now: float | None = None) -> bool:
        """``queued -> running``; counts an attempt and clears stale progress."""
        now = time.time() if now is None else now
        cur = self._execute(
            "UPDATE jobs SET status = 'running', started_at = ?, attempts = attempts + 1, progress = NULL "
            "WHERE id = ? AND status = 'queued'",
            (now, job_id),
        )
        return cur.rowcount == 1

    def set_progress(self, job_id: str, progress: dict[str, Any]) -> None:
        self._execute(
            "UPDATE jobs SET progress = ? WHERE id = ? AND status = 'running'", (_dump(progress), job_id)
        )

    def finish(
        self,
        job_id: str,
        status: JobStatus,
        result: dict[str, Any] | None = None,
        error: dict[str, Any] | None = None,
        now: float | None = None,
    ) -> bool:
        """An active job becomes ``done``/``failed``/``cancelled``; False if it had finished already."""
        assert status in FINISHED
        now = time.time() if now is None else now
        cur = self._execute(
            "UPDATE jobs SET status = ?, finished_at = ?, result = ?, error = ? "
            "WHERE id = ? AND status IN ('queued', 'running')",
            (status, now, _dump(result), _dump(error), job_id),
        )
        return cur.rowcount == 1

    def recover(self, max_attempts: int, now: float | None = None) -> tuple[list[JobRecord], int]:
        """After a restart: jobs left ``running`` are re-queued, or failed as interrupted once they have
        used ``max_attempts`` starts.  Returns the jobs to queue again (oldest first) and how many failed."""
        now = time.time() if now is None else now
        error = _dump({
            "code": "interrupted",
            "message": f"the server stopped while this job was running (its last of {max_attempts} attempts)",
            "errors": [],
        })
        with self._lock:
            failed = self._db.execute(
                "UPDATE jobs SET status = 'failed', finished_at = ?, error = ? "
                "WHERE status = 'running' AND attempts >= ?",
                (now, error, max_attempts),
            ).rowcount
            self._db.execute("UPDATE jobs SET status = 'queued' WHERE status = 'running'")
            rows = self._db.execute(
                "SELECT * FROM jobs WHERE status = 'queued' ORDER BY created_at"
            ).fetchall()
        return [JobRecord.from_row(r) for r in rows], failed

    def purge(self, now: float | None = None) -> int:
        """Delete finished jobs older than ``result_ttl_s``; returns how many."""
        now = time.time() if now is None else now
        if self.result_ttl_s == float("inf"):
            return 0
        cur = self._execute(
            "DELETE FROM jobs WHERE status IN ('done', 'failed', 'cancelled') AND finished_at < ?",
            (now - self.result_ttl_s,),
        )
        return cur.rowcount

    def counts(self) -> dict[str, int]:
        with self._lock:
            rows = self._db.execute("SELECT status, COUNT(*) AS n FROM jobs GROUP BY status").fetchall()
        return {r["status"]: r["n"] for r in rows}
