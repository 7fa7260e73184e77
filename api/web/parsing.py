"""Where request bodies are parsed: never on the event loop, and large ones not even in the server process.

Small bodies (up to ``LARGE_BODY_BYTES``) are validated in the request thread pool: milliseconds.  Larger
ones go to a parser process (``ParserPool``, ``PARSE_PROCESSES`` of them): decoding and validating a
multi-megabyte certificate is seconds of C calls (``json.loads``, pydantic, numpy) that hold the GIL, and
about 20x the body in Python objects.  In a thread of the server they would stall ``/health`` and every
other request for as long and raise the server's resident memory by as much; in a parser process they do
neither, and only the body and the small ``TaskSpec`` (or the ``ApiError``) cross the pipe.  The parser
processes come from the same forkserver as the solve workers and hold at most ``PARSE_PROCESSES`` bodies'
worth of objects at once, so they also bound the memory whatever the number of clients.  A parser process
that dies (killed, out of memory) costs that request a 503 and is replaced on the next one; parser
processes exit by themselves when the server dies.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import ctypes
import gc
import logging
import multiprocessing
import os
import select
import threading
import time
from concurrent.futures.process import BrokenProcessPool

from starlette.concurrency import run_in_threadpool

from api.settings import Settings
from api.web.errors import ApiError
from api.web.schemas import parse_verify_body
from api.workers.tasks import TaskSpec

log = logging.getLogger(__name__)

LARGE_BODY_BYTES = 64 * 1024
"""Bodies larger than this are parsed in a parser process; smaller ones in the request thread pool."""

PARSE_PROCESSES = 2
"""Parser processes: large bodies validated at the same time (the rest wait in line)."""


def _trim_heap() -> None:
    """Hand the heap's free memory back to the operating system (glibc's ``malloc_trim``; a no-op on
    other C libraries), so a parser process does not keep the tens of MB a large body needed."""
    trim = getattr(ctypes.CDLL(None), "malloc_trim", None)
    if trim is not None:
        trim(0)


ORPHAN_CHECK_S = 1.0
"""Where ``pidfd_open`` is missing, a parser process checks this often (s) whether the server lives."""


def _exit_with(server_pid: int) -> None:
    """The parser process's initializer: exit as soon as the server process ends, even by SIGKILL (a
    ``ProcessPoolExecutor`` worker would otherwise wait on its queue for ever, and keep the forkserver
    alive with it).  Waits on a pidfd of the server (Linux 5.3+; it becomes readable when the process
    ends, zombie or not), else polls."""

    def watch() -> None:
        try:
            fd = os.pidfd_open(server_pid)
        except (AttributeError, OSError):
            with contextlib.suppress(OSError):
                while True:
                    os.kill(server_pid, 0)
                    time.sleep(ORPHAN_CHECK_S)
        else:
            select.select([fd], [], [])
        os._exit(0)

    threading.Thread(target=watch, name="server-watch", daemon=True).start()


def _parse_large(raw: bytes, settings: Settings) -> TaskSpec:
    """``parse_verify_body`` in a parser process, its memory given back afterwards."""
    try:
        return parse_verify_body(raw, settings)
    finally:
        gc.collect()
        _trim_heap()


class ParserPool:
    """``processes`` parser processes for large bodies (started lazily, from the forkserver)."""

    def __init__(self, processes: int = PARSE_PROCESSES, start_method: str = "forkserver"):
        self.processes = processes
        self._ctx = multiprocessing.get_context(start_method)
        self._lock = threading.Lock()
        self._executor: concurrent.futures.ProcessPoolExecutor | None = None

    def _pool(self) -> concurrent.futures.ProcessPoolExecutor:
        with self._lock:
            if self._executor is None:
                self._executor = concurrent.futures.ProcessPoolExecutor(
                    self.processes, mp_context=self._ctx, initializer=_exit_with, initargs=(os.getpid(),)
                )
            return self._executor

    def _discard(self, broken: concurrent.futures.ProcessPoolExecutor) -> None:
        with self._lock:
            if self._executor is broken:
                self._executor = None
        broken.shutdown(wait=False, cancel_futures=True)

    async def parse(self, raw: bytes, settings: Settings) -> TaskSpec:
        """``parse_verify_body(raw, settings)`` off the event loop: in the thread pool for small bodies,
        in a parser process for large ones; raises ``ApiError`` (400/422, or 503 if the parser died)."""
        if len(raw) <= LARGE_BODY_BYTES:
            return await run_in_threadpool(parse_verify_body, raw, settings)
        pool = self._pool()
        try:
            return await asyncio.wrap_future(pool.submit(_parse_large, raw, settings))
        except BrokenProcessPool:
            log.error("a parser process died while validating a %d-byte body; starting new ones", len(raw))
            self._discard(pool)
            raise ApiError(503, "the parser process died while validating this body; retry",
                           headers={"Retry-After": "2"}) from None

    def shutdown(self) -> None:
        """Stop the parser processes (waiting parses are cancelled)."""
        with self._lock:
            executor, self._executor = self._executor, None
        if executor is not None:
            executor.shutdown(wait=True, cancel_futures=True)
