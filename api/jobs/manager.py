"""Jobs: the pool's tasks, persisted in the ``JobStore`` so that they outlive the server process.

``JobManager.submit`` writes the job, then queues it; the pool's callbacks (run on its slot threads)
move the row through ``running`` (with throttled progress) to its final state.  ``recover`` runs at
startup and queues again whatever a previous server left unfinished, checked against the limits of the
server that recovers it (a job over them fails as ``invalid``, naming the field and the limit).
"""

from __future__ import annotations

import dataclasses
import logging
import time
import uuid
from collections.abc import Callable
from typing import Any

from api.jobs.job_record import FINISHED, JobRecord
from api.jobs.store import JobStore
from api.settings import Settings
from api.web.schemas import limit_errors
from api.workers.pool import PoolClosedError, PoolFullError, WorkerPool
from api.workers.pool_task import Task, TaskOutcome
from api.workers.tasks import TaskSpec
from verifier.results import Progress

log = logging.getLogger(__name__)

PROGRESS_WRITE_INTERVAL_S = 0.25
"""A running job's progress is written to SQLite at most this often (s)."""


class JobManager:
    """Submit, cancel and recover jobs (``store`` is the truth; ``pool`` does the work)."""

    def __init__(self, store: JobStore, pool: WorkerPool, settings: Settings):
        self.store, self.pool, self.settings = store, pool, settings
        self._unrecorded: dict[str, dict[str, Any]] = {}  # job id -> the error the store could not take

    def get(self, job_id: str) -> JobRecord | None:
        """The job as the store has it, or None; a job whose final state the store could not record
        (see ``_finished``) reads as ``failed`` with that reason."""
        record = self.store.get(job_id)
        error = self._unrecorded.get(job_id)
        if record is None or error is None or record.status in FINISHED:
            return record
        return dataclasses.replace(record, status="failed", finished_at=time.time(), error=error)

    def submit(self, spec: TaskSpec) -> JobRecord:
        """Persist and queue a job; raises ``PoolFullError`` over capacity and ``PoolClosedError`` during
        shutdown (and then persists nothing)."""
        job_id = uuid.uuid4().hex
        record = self.store.create(job_id, spec)
        try:
            self._queue(job_id, spec, force=False)
        except (PoolFullError, PoolClosedError):
            self.store.delete(job_id)
            raise
        return record

    def cancel(self, job_id: str) -> bool:
        """Cancel a queued or running job; False when it had already finished."""
        if not self.store.finish(job_id, "cancelled"):
            return False
        self.pool.cancel(job_id)
        log.info("job %s cancelled", job_id)
        return True

    def recover(self) -> None:
        """Re-queue the jobs an earlier server left queued or running (see ``JobStore.recover``)."""
        requeued, failed = self.store.recover(self.settings.max_attempts)
        over = 0
        for record in requeued:
            spec = self.store.spec(record)
            errors = [] if spec is None else limit_errors(spec.time_limit_s, spec.neurons, self.settings)
            if spec is None or errors:
                over += 1
                message = ("after a restart, this job exceeds the server's current limits" if errors
                           else "the job's certificate is missing from the store")
                error = {"code": "invalid", "message": message, "errors": [list(e) for e in errors]}
                self.store.finish(record.id, "failed", error=error)
                log.warning("job %s not recovered: %s %s", record.id, message, errors)
                continue
            spec = dataclasses.replace(spec, ray_address=self.settings.ray_address)
            self._queue(record.id, spec, force=True)
        if requeued or failed:
            log.info("recovered jobs: %d re-queued, %d failed as interrupted, %d over the current limits",
                     len(requeued) - over, failed, over)

    def purge(self) -> int:
        """Delete finished jobs past the result expiry."""
        removed = self.store.purge()
        if removed:
            log.info("expired %d finished jobs", removed)
        return removed

    def _queue(self, job_id: str, spec: TaskSpec, force: bool) -> Task:
        task = self.pool.submit(
            spec,
            task_id=job_id,
            on_start=lambda: self._started(job_id),
            on_progress=self._progress_writer(job_id),
            force=force,
        )
        task.future.add_done_callback(lambda fut: self._finished(job_id, fut.result()))
        return task

    def _started(self, job_id: str) -> None:
        self.store.mark_running(job_id)
        log.info("job %s started", job_id)

    def _progress_writer(self, job_id: str) -> Callable[[Progress], None]:
        """Writes at most one report per ``PROGRESS_WRITE_INTERVAL_S``, but always the first of each
        condition (so the job's progress moves through positivity, decrease and invariance)."""
        last, condition = 0.0, None

        def write(progress: Progress) -> None:
            nonlocal last, condition
            now = time.monotonic()
            if now - last >= PROGRESS_WRITE_INTERVAL_S or progress.condition != condition:
                last, condition = now, progress.condition
                try:
                    self.store.set_progress(job_id, dataclasses.asdict(progress))
                except Exception as exc:  # noqa: BLE001 - progress is advisory; the solve goes on
                    log.warning("job %s: progress not stored: %s: %s", job_id, type(exc).__name__, exc)

        return write

    def _finished(self, job_id: str, outcome: TaskOutcome) -> None:
        """The pool's done callback: the job's final state.  It cannot leave the job active: an answer
        that cannot be stored (not JSON, or the write fails) makes the job ``failed`` with code
        ``damaged`` and the reason instead."""
        if outcome.error is not None and outcome.error.code == "shutdown":
            return  # left queued/running in the store: the next server re-queues it
        error = None
        if outcome.error is not None:
            error = dataclasses.asdict(outcome.error)
            error["errors"] = [list(e) for e in outcome.error.errors]
        try:
            if self.store.finish(job_id, outcome.status, result=outcome.report, error=error):
                log.info("job %s %s", job_id, outcome.status)
            return
        except Exception as exc:  # noqa: BLE001 - e.g. a non-finite float in a report, a failing disk
            reason = f"{type(exc).__name__}: {exc}"
        log.error("job %s: its %s answer cannot be stored (%s); failing it", job_id, outcome.status, reason)
        error = {"code": "damaged", "message": f"the job's answer could not be stored ({reason})", "errors": []}
        try:
            self.store.finish(job_id, "failed", error=error)
        except Exception as exc:  # noqa: BLE001 - the store itself is failing: keep the state in memory
            log.error("job %s: the store cannot record its failure either (%s: %s)", job_id, type(exc).__name__,
                      exc)
            self._unrecorded[job_id] = error
