"""The server's handle on one worker process (``api.workers.worker.worker_main`` runs inside it): its task
connection and lifeline pipes, the wait for its ``ready``, the liveness check and the kill.

The server process never imports ``api.workers.worker``: it imports the verifier's solver stack (scipy, HiGHS),
which only the workers need, and the forkserver preloads it for them (``api.workers.pool``).
"""

from __future__ import annotations

import os
from multiprocessing.connection import Connection
from typing import Any


def run_worker(conn: Connection, lifeline: Connection, target: str) -> None:
    """A worker process's entry point: ``api.workers.worker.worker_main``, imported here, in the worker (where
    it is already loaded: the forkserver preloads it), never in the server process."""
    from api.workers.worker import worker_main  # heavy (the solver stack) and needed only in the worker

    worker_main(conn, lifeline, target)


def pid_alive(pid: int) -> bool:
    """The process exists (signal 0 checks without sending anything)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class WorkerProcess:
    """One worker process with its task connection and lifeline."""

    def __init__(self, ctx: Any, target: str):
        self.conn, child_conn = ctx.Pipe(duplex=True)
        lifeline_r, self._lifeline_w = ctx.Pipe(duplex=False)
        self.process = ctx.Process(
            target=run_worker, args=(child_conn, lifeline_r, target), name="lyapcert-worker", daemon=True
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
        """The process runs (False also once the forkserver that started it died: the slot replaces it)."""
        return self.process.is_alive()

    def kill(self) -> None:
        """Kill the process now (SIGKILL) and reap it."""
        if self.process.is_alive():
            self.process.kill()
        self.process.join(timeout=10)
        for conn in (self.conn, self._lifeline_w):
            conn.close()
