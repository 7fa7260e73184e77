"""The SQLite job store: every job, its request, progress and result survive a server restart.

Two tables.  ``jobs`` holds one small row per job (decoded as ``api.jobs.job_record.JobRecord``): status, the
request's options, times, progress, result and error; every status read touches only this table.
``specs`` holds the one compact copy of an active job's certificate (zlib-compressed JSON, see
``api.workers.tasks``), written once at submission and deleted when the job finishes, so a finished job keeps only
its answer.  Times are Unix seconds (float).

Status moves only forward, ``queued -> running -> done | failed | cancelled`` (and ``running -> queued``
when a restarted server re-queues an interrupted job), and every transition is a conditional ``UPDATE`` so
that a cancel racing a finishing solve has exactly one winner.  Access is serialised by a lock on one
connection (WAL mode).  A store of an older schema is migrated when it is opened (``SCHEMA_VERSION``).

Retention: finished jobs are deleted ``result_ttl_s`` after they finish, and the oldest finished jobs go
first whenever the file passes ``max_bytes``.  Space is given back to the file system: the database uses
incremental auto-vacuum and the write-ahead log is truncated after each purge.

One server per store: ``api.jobs.store_file.lock_store``.  ``JobStore.check`` finds a damaged file (SQLite's
``quick_check``) or a row that does not decode before the server listens; a row damaged later reads as a
``failed`` job with code ``damaged``.
"""

from __future__ import annotations

import json
import logging
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any, cast

from api.jobs.job_record import FINISHED, DamagedRowError, JobRecord, JobStatus
from api.jobs.store_file import StoreError, check_store_path
from api.workers.tasks import TaskSpec
from verifier.options import CONDITIONS, Condition, Mode, Strategy

log = logging.getLogger(__name__)

SCHEMA_VERSION = 3
"""1: one table; 2: certificates in ``specs``; 3: the request's ``strategy``."""

_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    id           TEXT PRIMARY KEY,
    status       TEXT NOT NULL,
    conditions   TEXT NOT NULL,
    mode         TEXT NOT NULL,
    time_limit_s REAL NOT NULL,
    neurons      INTEGER NOT NULL,
    ray_address  TEXT,
    strategy     TEXT NOT NULL DEFAULT 'auto',
    spec_bytes   INTEGER NOT NULL,
    created_at   REAL NOT NULL,
    started_at   REAL,
    finished_at  REAL,
    attempts     INTEGER NOT NULL DEFAULT 0,
    progress     TEXT,
    result       TEXT,
    error        TEXT
);
CREATE INDEX IF NOT EXISTS jobs_status ON jobs (status, created_at);
CREATE INDEX IF NOT EXISTS jobs_finished ON jobs (finished_at);
CREATE TABLE IF NOT EXISTS specs (
    id          TEXT PRIMARY KEY,
    certificate BLOB NOT NULL
);
"""

_COLUMNS = (
    "id, status, conditions, mode, time_limit_s, neurons, ray_address, strategy, spec_bytes, created_at, "
    "started_at, finished_at, attempts, progress, result, error"
)

WAL_LIMIT_BYTES = 4 * 1024 * 1024
"""The write-ahead log is truncated to this after a checkpoint (SQLite's ``journal_size_limit``)."""


def _dump(value: Any) -> str | None:
    return None if value is None else json.dumps(value, allow_nan=False)


class JobStore:
    """Jobs in one SQLite file (``path``; ``:memory:`` for a throwaway store).  Finished jobs older than
    ``result_ttl_s`` are invisible at once and deleted by ``purge``, which also deletes the oldest finished
    jobs while the file is larger than ``max_bytes``.  Raises ``StoreError`` when the file cannot be
    opened and written."""

    def __init__(self, path: str | Path, result_ttl_s: float = float("inf"), max_bytes: int | None = None):
        self.path, self.result_ttl_s, self.max_bytes = str(path), result_ttl_s, max_bytes
        if self.path != ":memory:":
            check_store_path(Path(path))
        self._lock = threading.Lock()
        try:
            self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None, timeout=30)
            self._db.row_factory = sqlite3.Row
            with self._lock:
                self._open()
        except sqlite3.Error as exc:
            raise StoreError(f"job store {path}: {exc}") from None

    def _open(self) -> None:
        db = self._db
        old = db.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'jobs'").fetchone()
        version = db.execute("PRAGMA user_version").fetchone()[0]
        if old is None:
            db.execute("PRAGMA auto_vacuum = INCREMENTAL")  # only takes effect before the first table
        db.execute("PRAGMA journal_mode = WAL")
        db.execute("PRAGMA synchronous = NORMAL")
        db.execute(f"PRAGMA journal_size_limit = {WAL_LIMIT_BYTES}")
        db.execute("BEGIN IMMEDIATE")  # fails here, not on the first job, when the file is read-only
        try:
            if old is not None and version < 2:
                self._migrate_v1()
            elif old is not None and version < SCHEMA_VERSION:
                db.execute("ALTER TABLE jobs ADD COLUMN strategy TEXT NOT NULL DEFAULT 'auto'")
            for statement in _SCHEMA.split(";"):
                if statement.strip():
                    db.execute(statement)
            db.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
            db.execute("COMMIT")
        except BaseException:
            db.execute("ROLLBACK")
            raise

    def _migrate_v1(self) -> None:
        """A store of version 1 (one table with the request as JSON text): finished jobs keep their
        answers; unfinished ones are failed (their requests are not carried over: submit them again)."""
        db = self._db
        db.execute("ALTER TABLE jobs RENAME TO jobs_v1")
        db.execute("DROP INDEX IF EXISTS jobs_status")
        for statement in _SCHEMA.split(";"):
            if statement.strip():
                db.execute(statement)
        now = time.time()
        error = _dump({"code": "interrupted", "message": "the job store was upgraded while this job was "
                       "unfinished; submit it again", "errors": []})
        rows = db.execute("SELECT * FROM jobs_v1").fetchall()
        for row in rows:
            request = json.loads(row["request"])
            finished = row["status"] in FINISHED
            db.execute(
                f"INSERT INTO jobs ({_COLUMNS}) VALUES (?, ?, ?, ?, ?, 0, ?, 'auto', 0, ?, ?, ?, ?, NULL, ?, ?)",
                (row["id"], row["status"] if finished else "failed", json.dumps(request["conditions"]),
                 request["mode"], request["time_limit_s"], request.get("ray_address"), row["created_at"],
                 row["started_at"], row["finished_at"] if finished else now, row["attempts"], row["result"],
                 row["error"] if finished else error),
            )
        db.execute("DROP TABLE jobs_v1")
        log.warning("job store %s upgraded to version %d (%d jobs)", self.path, SCHEMA_VERSION, len(rows))

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def _execute(self, sql: str, params: tuple[Any, ...] = ()) -> sqlite3.Cursor:
        with self._lock:
            return self._db.execute(sql, params)

    def create(self, job_id: str, spec: TaskSpec, now: float | None = None) -> JobRecord:
        """Insert a queued job and its certificate."""
        now = time.time() if now is None else now
        with self._lock:
            self._db.execute("BEGIN")
            try:
                self._db.execute(
                    "INSERT INTO jobs (id, status, conditions, mode, time_limit_s, neurons, ray_address, "
                    "strategy, spec_bytes, created_at) VALUES (?, 'queued', ?, ?, ?, ?, ?, ?, ?, ?)",
                    (job_id, json.dumps(list(spec.checks)), spec.mode, spec.time_limit_s, spec.neurons,
                     spec.ray_address, spec.strategy, len(spec.certificate), now),
                )
                self._db.execute("INSERT INTO specs (id, certificate) VALUES (?, ?)", (job_id, spec.certificate))
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
        record = self.get(job_id)
        assert record is not None
        return record

    def get(self, job_id: str, now: float | None = None) -> JobRecord | None:
        """The job (never its certificate), or None when unknown or expired; a row that does not decode
        is a ``failed`` job with code ``damaged`` (``JobRecord.damaged``)."""
        now = time.time() if now is None else now
        with self._lock:
            row = self._db.execute(f"SELECT {_COLUMNS} FROM jobs WHERE id = ?", (job_id,)).fetchone()
        if row is None:
            return None
        try:
            record = JobRecord.from_row(row)
        except DamagedRowError as exc:
            log.error("job store %s: %s", self.path, exc)
            return JobRecord.damaged(row, str(exc), self.path)
        if record.finished_at is not None and record.finished_at < now - self.result_ttl_s:
            return None
        return record

    def check(self) -> None:
        """Raise ``StoreError`` (one line naming the path) when the file is damaged (SQLite's
        ``quick_check``) or some row of ``jobs`` does not decode (``JobRecord.from_row``)."""
        advice = "move it aside (or delete it) to start with an empty store"
        try:
            with self._lock:
                found = [r[0] for r in self._db.execute("PRAGMA quick_check(1)").fetchall()]
                if found != ["ok"]:
                    reason = " ".join(str(found[0]).split())  # SQLite's report spans lines
                    raise StoreError(f"job store {self.path}: the file is damaged ({reason}); {advice}")
                for row in self._db.execute(f"SELECT {_COLUMNS} FROM jobs"):
                    JobRecord.from_row(row)
        except DamagedRowError as exc:
            raise StoreError(f"job store {self.path}: damaged row, {exc}; {advice}") from None
        except sqlite3.Error as exc:
            raise StoreError(f"job store {self.path}: the file is damaged ({exc}); {advice}") from None

    def spec(self, record: JobRecord) -> TaskSpec | None:
        """The job's ``TaskSpec``, or None once its certificate is gone (the job finished)."""
        with self._lock:
            row = self._db.execute("SELECT certificate FROM specs WHERE id = ?", (record.id,)).fetchone()
        if row is None:
            return None
        return TaskSpec(
            certificate=bytes(row["certificate"]),
            conditions=cast("tuple[Condition, ...]", tuple(c for c in record.conditions if c in CONDITIONS)),
            mode=cast("Mode", record.mode),
            time_limit_s=record.time_limit_s,
            neurons=record.neurons,
            ray_address=record.ray_address,
            strategy=cast("Strategy", record.strategy),
            sublevel="invariance" in record.conditions,
        )

    def delete(self, job_id: str) -> None:
        with self._lock:
            self._db.execute("DELETE FROM specs WHERE id = ?", (job_id,))
            self._db.execute("DELETE FROM jobs WHERE id = ?", (job_id,))
            self._db.executescript("PRAGMA incremental_vacuum;")  # execute() would free one page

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
        """An active job becomes ``done``/``failed``/``cancelled`` and its certificate is deleted (its
        space given back); False if it had finished already."""
        assert status in FINISHED
        now = time.time() if now is None else now
        with self._lock:
            cur = self._db.execute(
                "UPDATE jobs SET status = ?, finished_at = ?, result = ?, error = ? "
                "WHERE id = ? AND status IN ('queued', 'running')",
                (status, now, _dump(result), _dump(error), job_id),
            )
            if cur.rowcount != 1:
                return False
            self._db.execute("DELETE FROM specs WHERE id = ?", (job_id,))
            self._db.executescript("PRAGMA incremental_vacuum;")  # execute() would free one page
        return True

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
            self._db.execute("DELETE FROM specs WHERE id IN (SELECT id FROM jobs WHERE status IN "
                             "('done', 'failed', 'cancelled'))")
            self._db.execute("UPDATE jobs SET status = 'queued' WHERE status = 'running'")
            rows = self._db.execute(
                f"SELECT {_COLUMNS} FROM jobs WHERE status = 'queued' ORDER BY created_at"
            ).fetchall()
        records = []
        for row in rows:
            try:
                records.append(JobRecord.from_row(row))
            except DamagedRowError as exc:  # fail it: it cannot be run again
                damaged = JobRecord.damaged(row, str(exc), self.path)
                self.finish(damaged.id, "failed", error=damaged.error, now=now)
                failed += 1
        return records, failed

    def size_bytes(self) -> int:
        """The bytes the store uses in its file (pages in use; the write-ahead log aside)."""
        with self._lock:
            pages = self._db.execute("PRAGMA page_count").fetchone()[0]
            free = self._db.execute("PRAGMA freelist_count").fetchone()[0]
            size = self._db.execute("PRAGMA page_size").fetchone()[0]
        return (pages - free) * size

    def purge(self, now: float | None = None) -> int:
        """Delete finished jobs older than ``result_ttl_s``, then the oldest finished jobs while the store
        is over ``max_bytes``; give the space back.  Returns how many jobs were deleted."""
        now = time.time() if now is None else now
        removed = 0
        with self._lock:
            if self.result_ttl_s != float("inf"):
                removed += self._db.execute(
                    "DELETE FROM jobs WHERE status IN ('done', 'failed', 'cancelled') AND finished_at < ?",
                    (now - self.result_ttl_s,),
                ).rowcount
        while self.max_bytes is not None and self.size_bytes() > self.max_bytes:
            with self._lock:
                oldest = self._db.execute(
                    "SELECT id FROM jobs WHERE status IN ('done', 'failed', 'cancelled') "
                    "ORDER BY finished_at LIMIT 8"
                ).fetchall()
                if not oldest:
                    break
                self._db.executemany("DELETE FROM jobs WHERE id = ?", [(r["id"],) for r in oldest])
                self._db.executescript("PRAGMA incremental_vacuum;")  # execute() would free one page
            removed += len(oldest)
        with self._lock:
            self._db.executescript("PRAGMA incremental_vacuum;")  # execute() would free one page
            self._db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        return removed

    def counts(self) -> dict[str, int]:
        with self._lock:
            rows = self._db.execute("SELECT status, COUNT(*) AS n FROM jobs GROUP BY status").fetchall()
        return {r["status"]: r["n"] for r in rows}
