"""The job store's file: checks that its path can work, and the lock that gives a store one server.

``lock_store`` holds an exclusive ``flock`` on ``<path>.lock`` for the life of the server process (a
second server on the same file would re-queue the first's jobs).  ``check_store_path`` turns a path that
cannot work into one line naming the reason, before SQLite gives a vaguer answer.  Both raise
``StoreError``, as does ``api.jobs.store.JobStore``.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path
from typing import IO


class StoreError(Exception):
    """The job store cannot be opened or written, is damaged or is in use by another server; the message
    is one line naming the path and the reason."""


_held_locks: dict[str, IO[str]] = {}


def lock_store(path: str | Path) -> None:
    """Hold an exclusive advisory lock (``fcntl.flock``) on ``<path>.lock`` for the rest of this process,
    so that one server owns a job store (a second would re-queue the first's jobs).  Idempotent within a
    process; the lock dies with the process, even by SIGKILL.  Raises ``StoreError`` when another process
    holds it (naming the store, the lock file and that process's pid)."""
    if str(path) == ":memory:":
        return
    check_store_path(Path(path))
    lock_path = Path(f"{path}.lock")
    key = str(lock_path.resolve())
    if key in _held_locks:
        return
    try:
        handle = lock_path.open("a+", encoding="utf-8")
    except OSError as exc:
        raise StoreError(f"job store {path}: cannot open its lock file {lock_path}: {exc.strerror or exc}") from None
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.seek(0)
        pid = handle.read().strip()
        handle.close()
        owner = f" (pid {pid})" if pid.isdigit() else ""
        raise StoreError(f"job store {path}: in use by another server{owner}; one server per store "
                         f"(lock file {lock_path})") from None
    handle.seek(0)
    handle.truncate()
    handle.write(f"{os.getpid()}\n")
    handle.flush()
    _held_locks[key] = handle


def check_store_path(path: Path) -> None:
    """Raise ``StoreError`` for a store path that cannot work, before SQLite gives a vaguer answer."""
    if path.is_dir():
        raise StoreError(f"job store {path}: is a directory, not a file")
    parent = path.parent
    for ancestor in (parent, *parent.parents):
        if ancestor.exists():
            if not ancestor.is_dir():
                raise StoreError(f"job store {path}: {ancestor} is a file, not a directory")
            break
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StoreError(f"job store {path}: cannot create {parent}: {exc.strerror or exc}") from None
    if path.exists() and not os.access(path, os.R_OK | os.W_OK):
        raise StoreError(f"job store {path}: the file is not readable and writable by this user")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise StoreError(f"job store {path}: the directory {parent} is not writable (SQLite needs its WAL there)")
