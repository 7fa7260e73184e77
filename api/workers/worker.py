"""What runs inside a worker process: receive a task, verify it, send the report back.

Protocol over one duplex ``multiprocessing`` connection (all messages are tuples):

* parent -> worker: ``("run", task_id, TaskSpec)`` or ``("stop",)``
* worker -> parent: ``("ready", pid)`` once, then per task ``("started", task_id, None)`` as soon as the
  task is received, any number of ``("progress", task_id, Progress)`` and exactly one
  ``("done", task_id, report_json)`` or ``("error", task_id, TaskError)``.  A worker that dies before
  ``started`` never began the task, so the pool runs it on another worker.

A second, one-way *lifeline* pipe is held open by the parent; when the parent dies (even by SIGKILL) the
worker sees end-of-file on it and exits, so no orphaned solve keeps running.  Cancellation is done by the
parent killing this process, so nothing here needs to be interruptible.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import logging
import math
import os
import threading
import time
import traceback
from multiprocessing.connection import Connection
from typing import Any

from api.workers.tasks import TaskError, TaskSpec
from verifier.model.certificate_io import CertificateError, parse_certificate
from verifier.results import Progress, VerificationReport
from verifier.solvers.ray_executor import ExecutionError

log = logging.getLogger(__name__)

PROGRESS_INTERVAL_S = 0.2
"""Progress messages are sent at most this often (s); the latest one always wins."""


def resolve_target(target: str) -> Any:
    """Import ``module:function``."""
    module_name, _, attr = target.partition(":")
    return getattr(importlib.import_module(module_name), attr)


def _finite(value: float | None) -> float | None:
    return value if value is None or math.isfinite(value) else None


class _ProgressSender:
    """A thread-safe, throttled ``ProgressCallback`` that forwards ``Progress`` to the parent: at most one
    report per ``PROGRESS_INTERVAL_S``, but always the first of each condition (the job moves through them)."""

    def __init__(self, conn: Connection, lock: threading.Lock, task_id: str):
        self._conn, self._lock, self._task_id = conn, lock, task_id
        self._last = 0.0
        self._condition: str | None = None

    def __call__(self, progress: Progress) -> None:
        now = time.monotonic()
        if now - self._last < PROGRESS_INTERVAL_S and progress.condition == self._condition:
            return
        self._last, self._condition = now, progress.condition
        clean = dataclasses.replace(
            progress,
            elapsed_s=float(progress.elapsed_s),
            best_bound=_finite(progress.best_bound),
            best_violation=_finite(progress.best_violation),
            nodes=int(progress.nodes),
        )
        try:
            with self._lock:
                self._conn.send(("progress", self._task_id, clean))
        except (OSError, ValueError):  # parent gone; the lifeline ends us
            pass


def _watch_lifeline(lifeline: Connection) -> None:
    def watch() -> None:
        with contextlib.suppress(EOFError, OSError):
            lifeline.recv()
        os._exit(0)

    threading.Thread(target=watch, name="lifeline", daemon=True).start()


def _run(verify: Any, spec: TaskSpec, progress: _ProgressSender) -> tuple[str, Any]:
    try:
        cert = parse_certificate(spec.document())
        report = verify(cert, spec.options(progress))
        if not isinstance(report, VerificationReport):
            raise TypeError(f"the verifier returned {type(report).__name__}, not a VerificationReport")
        return "done", report.json_data()
    except CertificateError as exc:
        return "error", TaskError("invalid", str(exc), list(exc.errors))
    except ExecutionError as exc:  # the environment (e.g. the Ray cluster is unreachable), not a verdict
        return "error", TaskError("unavailable", str(exc))
    except Exception as exc:  # noqa: BLE001 - a verifier bug must not kill the worker
        log.error("verification failed:\n%s", traceback.format_exc())
        return "error", TaskError("internal", f"{type(exc).__name__}: {exc}")


def worker_main(conn: Connection, lifeline: Connection, target: str) -> None:
    """The worker process's entry point: serve tasks from ``conn`` until told to stop or orphaned."""
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s worker[%(process)d] %(levelname)s %(message)s"
    )
    _watch_lifeline(lifeline)
    send_lock = threading.Lock()
    verify, load_error = None, ""
    try:
        verify = resolve_target(target)
    except Exception as exc:  # noqa: BLE001 - reported per task as "unavailable"
        load_error = f"cannot load the verifier {target!r}: {type(exc).__name__}: {exc}"
        log.error("%s", load_error)
    with send_lock:
        conn.send(("ready", os.getpid()))
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        if message[0] != "run":
            return
        _, task_id, spec = message
        try:
            with send_lock:
                conn.send(("started", task_id, None))
        except (OSError, ValueError):
            return
        if verify is None:
            kind, payload = "error", TaskError("unavailable", load_error)
        else:
            kind, payload = _run(verify, spec, _ProgressSender(conn, send_lock, task_id))
        try:
            with send_lock:
                conn.send((kind, task_id, payload))
        except (OSError, ValueError):
            return
