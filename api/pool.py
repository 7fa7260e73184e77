"""A bounded pool of worker processes for CPU-bound solves, with progress and real cancellation.

Each of ``workers`` slots is a thread in the server process that owns one worker process (see
``api.worker``).  The slot takes a task from a bounded FIFO, sends it to its worker, relays progress and
resolves the task's future with a ``TaskOutcome``.  Cancelling a running task, a solve past its deadline or
a crashed worker all end the same way: the worker process is killed and the slot starts a fresh one, so a
worker is never left stuck.  The event loop only ever awaits futures; it never runs a solve.

Capacity: a task is accepted while the waiting tasks number fewer than the idle workers plus
``queue_size``; beyond that ``submit`` raises ``PoolFullError`` (the HTTP layer answers 503).
"""

from __future__ import annotations

import concurrent.futures
import logging
import multiprocessing
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing.connection import wait
from typing import Any, Literal

from api.worker import TaskError, TaskSpec, worker_main
from verifier.results import Progress

log = logging.getLogger(__name__)

READY_TIMEOUT_S = 120.0
"""How long a fresh worker may take to import the verifier and say ready."""


class PoolFullError(Exception):
    """Every worker is busy and the queue is full."""


class PoolClosedError(Exception):
    """The pool is shutting down."""


@dataclass(frozen=True)
class TaskOutcome:
    """How a task ended.  ``done``: ``report`` is the verifier's JSON report; ``failed``: ``error`` says
    why (codes of ``TaskError`` plus ``crashed``, ``deadline`` and ``shutdown``); ``cancelled``."""

    status: Literal["done", "failed", "cancelled"]
    report: dict[str, Any] | None = None
    error: TaskError | None = None

    @classmethod
    def failed(cls, code: str, message: str, errors: list[tuple[str, str]] | None = None) -> TaskOutcome:
        return cls("failed", error=TaskError(code, message, errors or []))  # type: ignore[arg-type]


@dataclass(eq=False)
class Task:
    """A submitted task.  ``future`` is a thread-safe ``concurrent.futures.Future[TaskOutcome]``;
    ``on_start``/``on_progress`` are called from the slot thread."""

    id: str
    spec: TaskSpec
    on_start: Callable[[], None] | None = None
    on_progress: Callable[[Progress], None] | None = None
    future: concurrent.futures.Future[TaskOutcome] = field(default_factory=concurrent.futures.Future)
    cancel_requested: bool = False
    state: Literal["queued", "running", "finished"] = "queued"

    def resolve(self, outcome: TaskOutcome) -> None:
        self.state = "finished"
        if not self.future.done():
            self.future.set_result(outcome)


class _Worker:
    """One worker process with its task connection and lifeline."""

    def __init__(self, ctx: Any, target: str):
        self.conn, child_conn = ctx.Pipe(duplex=True)
        lifeline_r, self._lifeline_w = ctx.Pipe(duplex=False)
        self.process = ctx.Process(
            target=worker_main, args=(child_conn, lifeline_r, target), name="lyapcert-worker", daemon=True
        )
        self.process.start()
        child_conn.close()
        lifeline_r.close()
        self.pid: int | None = None

    def wait_ready(self, timeout_s: float) -> bool:
        if not self.conn.poll(timeout_s):
            return False
        try:
            message = self.conn.recv()
        except (EOFError, OSError):
            return False
        if message[0] != "ready":
            return False
        self.pid = message[1]
        return True

    def alive(self) -> bool:
        return self.process.is_alive()

    def kill(self) -> None:
        """Kill the process now (SIGKILL) and reap it."""
        if self.process.is_alive():
            self.process.kill()
        self.process.join(timeout=10)
        for conn in (self.conn, self._lifeline_w):
            conn.close()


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
            self._ctx.set_forkserver_preload(["api.worker", "verifier.certificate", module])
        self.size, self.queue_size, self.target = workers, queue_size, target
        self.deadline_grace_s = deadline_grace_s
        self._cv = threading.Condition()
        self._pending: deque[Task] = deque()
        self._tasks: dict[str, Task] = {}
        self._running: dict[str, _Worker] = {}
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
            if not force and len(self._pending) >= self._idle + self.queue_size:
                raise PoolFullError(
                    f"all {self.size} workers are busy and {len(self._pending)} solves are waiting"
                )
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

    def stats(self) -> dict[str, Any]:
        """Counts for ``/health``: workers, ready (idle or busy), busy, queued, and the worker pids."""
        with self._cv:
            pids = [pid for pid in self._pids.values() if pid is not None]
            return {
                "workers": self.size,
                "ready": len(pids),
                "busy": len(self._running),
                "queued": len(self._pending),
                "queue_size": self.queue_size,
                "worker_pids": pids,
            }

    # -- slot threads -----------------------------------------------------------------------------------

    def _spawn(self, slot: int) -> _Worker | None:
        delay = 0.5
        while not self._closed:
            try:
                worker = _Worker(self._ctx, self.target)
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

    def _take(self) -> Task | None:
        with self._cv:
            self._idle += 1
            try:
                while not self._pending and not self._closed:
                    self._cv.wait()
                if self._closed:
                    return None
                task = self._pending.popleft()
                task.state = "running"
                return task
            finally:
                self._idle -= 1

    def _slot(self, slot: int) -> None:
        worker: _Worker | None = None
        while not self._closed:
            if worker is None or not worker.alive():
                if worker is not None:
                    worker.kill()
                worker = self._spawn(slot)
                if worker is None:
                    break
            task = self._take()
            if task is None:
                break
            with self._cv:
                self._running[task.id] = worker
            try:
                outcome, worker_ok = self._run(worker, task)
            except Exception as exc:  # noqa: BLE001 - e.g. a failing callback: fail the task, not the slot
                log.exception("slot %d: task %s failed in the pool", slot, task.id)
                outcome, worker_ok = TaskOutcome.failed("internal", f"{type(exc).__name__}: {exc}"), False
            with self._cv:
                self._running.pop(task.id, None)
                self._tasks.pop(task.id, None)
            if self._closed and outcome.status != "done":
                outcome = TaskOutcome.failed("shutdown", "the server shut down during the solve")
            if not worker_ok:
                with self._cv:
                    self._pids[slot] = None
                worker.kill()
                worker = None
            task.resolve(outcome)
        if worker is not None:
            worker.kill()

    def _run(self, worker: _Worker, task: Task) -> tuple[TaskOutcome, bool]:
        """Run one task on ``worker``; returns the outcome and whether the worker is still usable."""
        if task.cancel_requested:
            return TaskOutcome("cancelled"), True
        if task.on_start is not None:
            task.on_start()
        try:
            worker.conn.send(("run", task.id, task.spec))
        except (OSError, ValueError):
            return TaskOutcome.failed("crashed", "the worker process died before the solve started"), False
        deadline = time.monotonic() + task.spec.wall_budget_s(self.deadline_grace_s)
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                log.warning("task %s: past its deadline, killing worker %s", task.id, worker.pid)
                return TaskOutcome.failed(
                    "deadline", f"the solve ran past its deadline ({task.spec.wall_budget_s(0):g} s + grace)"
                ), False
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
