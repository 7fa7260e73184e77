"""A task as the pool holds it (``Task``: its spec, callbacks, future and dispatch state) and how it ended
(``TaskOutcome``), shared by the pool, the job manager and the ``/verify`` router."""

from __future__ import annotations

import concurrent.futures
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

from api.workers.tasks import ErrorCode, TaskError, TaskSpec
from verifier.results import Progress


@dataclass(frozen=True)
class TaskOutcome:
    """How a task ended.  ``done``: ``report`` is the verifier's JSON report; ``failed``: ``error`` says
    why (see ``api.workers.tasks.ErrorCode``); ``cancelled``."""

    status: Literal["done", "failed", "cancelled"]
    report: dict[str, Any] | None = None
    error: TaskError | None = None

    @classmethod
    def failed(cls, code: ErrorCode, message: str, errors: list[tuple[str, str]] | None = None) -> TaskOutcome:
        return cls("failed", error=TaskError(code, message, errors or []))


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
    dispatches: int = 0
    progress: dict[str, Progress] = field(default_factory=dict)
    """The latest progress report per condition (what a solve stopped at its deadline had proven)."""

    def resolve(self, outcome: TaskOutcome) -> None:
        self.state = "finished"
        if not self.future.done():
            self.future.set_result(outcome)
