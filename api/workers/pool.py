"""A bounded pool of worker processes for CPU-bound solves, with progress and real cancellation.

Each of ``workers`` slots is a thread in the server process that owns one worker process (see
``api.workers.worker``).  The slot takes a task from a bounded FIFO, sends it to its worker, relays progress and
resolves the task's future with a ``TaskOutcome``.  Cancelling a running task, a solve past its deadline or
a crashed worker all end the same way: the worker process is killed and the slot starts a fresh one, so a
worker is never left stuck.  A solve past its deadline (the verifier overran its own time limits) still
ends ``done``, with an ``unknown`` report of what its progress had proven (``api.workers.tasks.deadline_report``).
The event loop only ever awaits futures; it never runs a solve.

Capacity: a task is accepted while the waiting tasks number fewer than the idle workers plus
``queue_size``; beyond that ``submit`` raises ``PoolFullError`` (the HTTP layer answers 503).

Dead workers: an idle slot checks its worker every ``HEALTH_CHECK_S`` and before each dispatch, and starts
a fresh one when it died (also when the forkserver died: multiprocessing starts a new one).  A worker that
dies after receiving a task but before acknowledging it never began the solve, so the task goes back to
the head of the queue (at most ``MAX_DISPATCHES`` times) instead of failing.
"""

from __future__ import annotations

import logging
import multiprocessing
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable
from multiprocessing.connection import wait
from typing import Any

from api.workers.pool_task import Task, TaskOutcome
from api.workers.tasks import TaskSpec, deadline_report
from api.workers.worker_process import WorkerProcess, pid_alive
from verifier.results import Progress

log = logging.getLogger(__name__)

READY_TIMEOUT_S = 120.0
"""How long a fresh worker may take to import the verifier and say ready."""

HEALTH_CHECK_S = 1.0
"""An idle slot checks that its worker process is alive this often (s)."""

ACK_TIMEOUT_S = 10.0
"""How long a worker may take to acknowledge a task it was sent (s)."""

MAX_DISPATCHES = 3
"""Times a task is sent to a worker that dies before starting it, before the task fails as crashed."""


class PoolFullError(Exception):
    """Every worker is busy and the queue is full."""


class PoolClosedError(Exception):
    """The pool is shutting down."""


class WorkerPool:
    """``workers`` worker processes fed from one bounded FIFO (see the module docstring)."""

    def __init__(
        self,
        workers: int,
        queue_size: int,
        target: str,
        deadline_grace_s: float = 30.0,
        start_method: str = "forkserver",
    ):
        self._ctx = multiprocessing.get_context(start_method)
        if start_method == "forkserver":
            module = target.partition(":")[0]
            self._ctx.set_forkserver_preload(["api.workers.worker", "verifier.model.certificate", module])
        self.size, self.queue_size, self.target = workers, queue_size, target
        self.deadline_grace_s = deadline_grace_s
        self._cv = threading.Condition()
        self._pending: deque[Task] = deque()
        self._tasks: dict[str, Task] = {}
        self._running: dict[str, WorkerProcess] = {}
        self._idle = 0
        self._pids: dict[int, int | None] = {}
        self._closed = False
        self._threads: list[threading.Thread] = []

    # -- lifecycle --------------------------------------------------------------------------------------

    def start(self) -> None:
        """Start the slot threads; each starts its worker process in the background."""
        for i in range(self.size):
            thread = threading.Thread(target=self._slot, args=(i,), name=f"pool-slot-{i}", daemon=True)
            thread.start()
            self._threads.append(thread)

    def shutdown(self, timeout_s: float = 10.0) -> None:
        """Stop accepting, fail waiting tasks with ``shutdown``, kill running solves and the workers."""
        with self._cv:
            self._closed = True
            pending = list(self._pending)
            self._pending.clear()
            running = list(self._running.values())
            self._cv.notify_all()
        for task in pending:
            task.resolve(TaskOutcome.failed("shutdown", "the server is shutting down"))
        for worker in running:
            worker.process.kill()  # the slot threads reap them
        with self._cv:
            self._cv.notify_all()
        for thread in self._threads:
            thread.join(timeout=timeout_s)

    # -- public API -------------------------------------------------------------------------------------

    def submit(
        self,
        spec: TaskSpec,
        task_id: str | None = None,
        on_start: Callable[[], None] | None = None,
        on_progress: Callable[[Progress], None] | None = None,
        force: bool = False,
    ) -> Task:
        """Queue a task.  Raises ``PoolFullError`` over capacity (unless ``force``: jobs being recovered),
        ``PoolClosedError`` after shutdown."""
        task = Task(task_id or uuid.uuid4().hex, spec, on_start, on_progress)
        with self._cv:
            if self._closed:
                raise PoolClosedError("the pool is shut down")
            if not force:
                self._check_room()
            self._pending.append(task)
            self._tasks[task.id] = task
            self._cv.notify()
        return task

    def cancel(self, task_id: str) -> bool:
        """Cancel a queued or running task (a running one's worker is killed and replaced).  Returns
        False when the task is unknown or already finished."""
        with self._cv:
            task = self._tasks.get(task_id)
            if task is None or task.state == "finished":
                return False
            task.cancel_requested = True
            queued = task.state == "queued"
            worker = None if queued else self._running.get(task_id)
            if queued:
                self._pending.remove(task)
                self._tasks.pop(task_id, None)
        if queued:
            task.resolve(TaskOutcome("cancelled"))
        elif worker is not None:
            worker.process.kill()  # the slot thread sees the death, reaps and replaces the worker
        return True

    def check_room(self) -> None:
        """Raise what ``submit`` would raise now (``PoolFullError``, ``PoolClosedError``); the HTTP layer
        calls it before it reads a request body."""
        with self._cv:
            self._check_room()

    def _check_room(self) -> None:
        if self._closed:
            raise PoolClosedError("the pool is shut down")
        if len(self._pending) >= self._idle + self.queue_size:
            raise PoolFullError(f"all {self.size} workers are busy and {len(self._pending)} solves are waiting")

    def stats(self) -> dict[str, Any]:
        """Counts for ``/health``: workers, ready (live, idle or busy), busy, queued, the live worker pids,
        and ``status``: ``degraded`` while fewer workers are ready than configured."""
        with self._cv:
            pids = [pid for pid in self._pids.values() if pid is not None and pid_alive(pid)]
            return {
                "status": "ok" if len(pids) == self.size else "degraded",
                "workers": self.size,
                "ready": len(pids),
                "busy": len(self._running),
                "queued": len(self._pending),
                "queue_size": self.queue_size,
                "worker_pids": pids,
            }

    # -- slot threads -----------------------------------------------------------------------------------

    def _spawn(self, slot: int) -> WorkerProcess | None:
        delay = 0.5
        while not self._closed:
            try:
                worker = WorkerProcess(self._ctx, self.target)
                if worker.wait_ready(READY_TIMEOUT_S):
                    with self._cv:
                        self._pids[slot] = worker.pid
                    log.info("slot %d: worker pid %s ready", slot, worker.pid)
                    return worker
                log.error("slot %d: worker did not start (exit code %s)", slot, worker.process.exitcode)
                worker.kill()
            except Exception:  # noqa: BLE001 - keep trying: a slot must never die
                log.exception("slot %d: cannot start a worker", slot)
            time.sleep(delay)
            delay = min(delay * 2, 30.0)
        return None

    def _take(self, worker: WorkerProcess) -> Task | None:
        """The next task, or None when the pool closes or ``worker`` died while idle (checked every
        ``HEALTH_CHECK_S`` and before handing out a task)."""
        with self._cv:
            self._idle += 1
            try:
                while not self._closed:
                    if not worker.alive():
                        return None
                    if self._pending:
                        task = self._pending.popleft()
                        task.state = "running"
                        self._running[task.id] = worker
                        return task
                    self._cv.wait(timeout=HEALTH_CHECK_S)
                return None
            finally:
                self._idle -= 1

    def _requeue(self, task: Task) -> bool:
        """Put a task that never started back at the head of the queue; False if it was cancelled."""
        with self._cv:
            self._running.pop(task.id, None)
            if task.cancel_requested or self._closed:
                return False
            task.state = "queued"
            self._pending.appendleft(task)
            self._cv.notify()
            return True

    def _slot(self, slot: int) -> None:
        worker: WorkerProcess | None = None
        while not self._closed:
            if worker is None or not worker.alive():
                if worker is not None:
                    log.warning("slot %d: worker %s died while idle; starting a new one", slot, worker.pid)
                    with self._cv:
                        self._pids[slot] = None
                    worker.kill()
                worker = self._spawn(slot)
                if worker is None:
                    break
            task = self._take(worker)
            if task is None:
                continue
            try:
                outcome, worker_ok = self._run(worker, task)
            except Exception as exc:  # noqa: BLE001 - e.g. a failing callback: fail the task, not the slot
                log.exception("slot %d: task %s failed in the pool", slot, task.id)
                outcome, worker_ok = TaskOutcome.failed("internal", f"{type(exc).__name__}: {exc}"), False
            if outcome is None:  # the worker died before it started the task: run it on a fresh one
                log.warning("slot %d: worker %s died before starting task %s; retrying it", slot, worker.pid,
                            task.id)
                with self._cv:
                    self._pids[slot] = None
                worker.kill()
                worker = None
                if self._requeue(task):
                    continue
                outcome = TaskOutcome("cancelled") if task.cancel_requested else TaskOutcome.failed(
                    "shutdown", "the server is shutting down")
            with self._cv:
                self._running.pop(task.id, None)
                self._tasks.pop(task.id, None)
            if self._closed and outcome.status != "done":
                outcome = TaskOutcome.failed("shutdown", "the server shut down during the solve")
            if not worker_ok and worker is not None:
                with self._cv:
                    self._pids[slot] = None
                worker.kill()
                worker = None
            task.resolve(outcome)
        if worker is not None:
            worker.kill()

    def _dispatch(self, worker: WorkerProcess, task: Task) -> bool:
        """Send the task and wait for the worker's acknowledgement; False when the worker died first."""
        task.dispatches += 1
        try:
            worker.conn.send(("run", task.id, task.spec))
            if not worker.conn.poll(ACK_TIMEOUT_S):
                return False
            message = worker.conn.recv()
        except (EOFError, OSError, ValueError):
            return False
        return message[0] == "started"

    def _run(self, worker: WorkerProcess, task: Task) -> tuple[TaskOutcome | None, bool]:
        """Run one task on ``worker``; returns the outcome (None: the worker died before starting it, so
        it may run elsewhere) and whether the worker is still usable."""
        if task.cancel_requested:
            return TaskOutcome("cancelled"), True
        if not self._dispatch(worker, task):
            if task.dispatches < MAX_DISPATCHES:
                return None, False
            return TaskOutcome.failed(
                "crashed", f"{task.dispatches} worker processes died before starting the solve"), False
        if task.on_start is not None:
            task.on_start()
        deadline = time.monotonic() + task.spec.wall_budget_s(self.deadline_grace_s)
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                budget = task.spec.wall_budget_s(self.deadline_grace_s)
                log.warning("task %s: past its deadline (%g s), killing worker %s", task.id, budget, worker.pid)
                return TaskOutcome("done", report=deadline_report(task.spec, task.progress, budget)), False
            ready = wait([worker.conn, worker.process.sentinel], timeout=min(remaining, 1.0))
            if task.cancel_requested:
                return TaskOutcome("cancelled"), False
            if worker.conn in ready or (ready and worker.conn.poll()):
                try:
                    message = worker.conn.recv()
                except (EOFError, OSError):
                    message = None
                if message is not None:
                    kind, _, payload = message
                    if kind == "progress":
                        task.progress[payload.condition] = payload
                        if task.on_progress is not None:
                            task.on_progress(payload)
                        continue
                    if kind == "done":
                        return TaskOutcome("done", report=payload), True
                    return TaskOutcome("failed", error=payload), True
            if ready or not worker.alive():
                worker.process.join(timeout=5)
                if task.cancel_requested:
                    return TaskOutcome("cancelled"), False
                code = worker.process.exitcode
                if self._closed:
                    log.info("task %s: stopped by the shutdown", task.id)
                    return TaskOutcome.failed("shutdown", "the server shut down during the solve"), False
                log.error("task %s: worker %s died (exit code %s)", task.id, worker.pid, code)
                return TaskOutcome.failed("crashed", f"the worker process died (exit code {code})"), False
