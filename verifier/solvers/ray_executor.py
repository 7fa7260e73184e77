"""Sub-problems as Ray tasks, for users who outgrow one machine (``--ray-address``).

The driver (``verifier.strategies.driver.Driver``) stays in this process: each task gets the cutoff and the time
left when it is submitted, outcomes are merged as they arrive, halves of split boxes are submitted in
turn, and in prove mode the remaining tasks are cancelled once a counterexample is confirmed.  The
compiled ``Problem`` travels once through Ray's object store.  The verdict does not depend on where or
in which order tasks run (worst mode: the best violation found so far only tightens the cutoffs of
tasks not yet submitted).  Ray itself is imported only when a cluster is asked for.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import socket
import threading
from typing import Any, Protocol

from verifier.compiled.problem import Problem
from verifier.options import Condition, VerifyOptions
from verifier.solvers.subproblem import BoxOutcome, BoxTask, solve_box

log = logging.getLogger(__name__)


def _solve_remote(problem: Problem, condition: Condition, task: BoxTask, options: VerifyOptions,
                  cutoff: float | None, time_limit_s: float | None) -> BoxOutcome:
    return solve_box(problem, condition, task, options, cutoff, time_limit_s)


class ExecutionError(RuntimeError):
    """The verifier could not run where it was asked to (Ray missing, unreachable or refusing): not a
    verdict.  The CLI exits 4 with this one-line message."""


def _host_port(address: str) -> tuple[str, int] | None:
    """``(host, port)`` of ``HOST:PORT`` or ``ray://HOST:PORT``; None for ``auto``/``local``/other forms."""
    rest = address.removeprefix("ray://")
    host, sep, port = rest.rpartition(":")
    if not sep or not port.isdigit() or not host:
        return None
    return host.strip("[]"), int(port)


def _reachable(host: str, port: int, timeout_s: float) -> str | None:
    """None if a TCP connection to ``host:port`` opens within ``timeout_s``, else why not."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return None
    except OSError as exc:
        return exc.strerror or str(exc) or type(exc).__name__


def _first_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:200] or type(exc).__name__


def connect(address: str, timeout_s: float = 10.0) -> Any:
    """``ray.init`` once and return the ``ray`` module.

    Address forms: ``local`` starts a single-machine cluster in this process (even if another one runs);
    ``auto`` joins the cluster started on this machine with ``ray start --head``; ``HOST:PORT`` joins a
    cluster by its GCS address (``ray start --head --port 6379`` gives ``HOST:6379``); ``ray://HOST:PORT``
    uses the Ray Client (needs ``ray[client]``; the head's client port, 10001 by default).  Raises
    ``ExecutionError`` within about ``timeout_s`` seconds when the cluster cannot be reached.
    """
    try:
        import ray  # optional dependency: the 'ray' extra
    except ImportError:
        raise ExecutionError("--ray-address needs Ray: pip install 'lyapcert[ray]'") from None
    if ray.is_initialized():
        return ray
    target = _host_port(address)
    if target is not None:
        why = _reachable(*target, timeout_s)
        if why is not None:
            raise ExecutionError(
                f"cannot reach a Ray cluster at {address} within {timeout_s:g} s ({why}); start one with "
                "`ray start --head`, or use --ray-address local"
            )
    if address == "local":  # starting one here cannot hang on an address; Ray wants the main thread for it
        try:
            ray.init(address="local", num_cpus=os.cpu_count() or 1, include_dashboard=False, log_to_driver=False,
                     logging_level=logging.ERROR)
        except Exception as exc:  # noqa: BLE001 - reported as one line
            raise ExecutionError(f"Ray could not start a local cluster: {_first_line(exc)}") from None
        return ray
    failure: list[BaseException] = []

    def init() -> None:
        try:
            ray.init(address=address, log_to_driver=False, logging_level=logging.ERROR)
        except BaseException as exc:  # reported to the caller below  # noqa: BLE001
            failure.append(exc)

    worker = threading.Thread(target=init, daemon=True, name="ray-connect")
    worker.start()
    worker.join(timeout_s)
    if worker.is_alive():
        raise ExecutionError(f"no answer from the Ray cluster at {address} within {timeout_s:g} s")
    if failure:
        raise ExecutionError(f"Ray could not connect to {address!r}: {_first_line(failure[0])}") from None
    return ray


class TaskDriver(Protocol):
    """What ``run_ray`` needs of the driver that owns a condition's shared state (``verifier.strategies.driver.Driver``,
    which stays in this process); a protocol, so this module does not import ``verifier.strategies.driver``."""

    problem: Problem
    condition: Condition
    options: VerifyOptions
    stop: threading.Event

    def cutoff(self) -> float | None: ...

    def time_left(self) -> float | None: ...

    def register(self, tasks: list[BoxTask], inherited: float | None = None) -> None: ...

    def record(self, outcome: BoxOutcome, task: BoxTask) -> tuple[BoxTask, ...]: ...

    def skipped(self, task: BoxTask) -> None: ...


def run_ray(driver: TaskDriver, tasks: list[BoxTask], address: str) -> None:
    """Solve every task (and the halves of split ones) as Ray tasks; merges into ``driver``."""
    ray = connect(address, driver.options.execution.ray_connect_timeout_s)
    remote = ray.remote(num_cpus=1)(_solve_remote)
    # progress callbacks and the stop event do not cross processes
    execution = dataclasses.replace(driver.options.execution, progress=None, ray_address=None, workers=1)
    options = dataclasses.replace(driver.options, execution=execution)
    problem_ref = ray.put(driver.problem)

    def submit(task: BoxTask) -> Any:
        return remote.remote(problem_ref, driver.condition, task, options, driver.cutoff(), driver.time_left())

    driver.register(tasks)
    task_of: dict[Any, BoxTask] = {}

    def start(task: BoxTask) -> Any:
        ref = submit(task)
        task_of[ref] = task
        return ref

    pending = [start(t) for t in tasks]
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        for ref in done:
            children = driver.record(ray.get(ref), task_of.pop(ref))
            if driver.stop.is_set():
                for other in pending:
                    ray.cancel(other, force=True)
                    driver.skipped(task_of.pop(other))
                pending = []
                break
            pending.extend(start(c) for c in children)
