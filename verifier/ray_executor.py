"""Sub-problems as Ray tasks, for users who outgrow one machine (``--ray-address``).

The driver (``verifier.verify.Driver``) stays in this process: each task gets the cutoff and the time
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
from typing import TYPE_CHECKING, Any

from verifier.options import Condition, VerifyOptions
from verifier.problem import Problem
from verifier.subproblem import BoxOutcome, BoxTask, solve_box

if TYPE_CHECKING:
    from verifier.verify import Driver

log = logging.getLogger(__name__)


def _solve_remote(problem: Problem, condition: Condition, task: BoxTask, options: VerifyOptions,
                  cutoff: float | None, time_limit_s: float | None) -> BoxOutcome:
    return solve_box(problem, condition, task, options, cutoff, time_limit_s)


def connect(address: str) -> Any:
    """``ray.init`` once: "local" starts a single-machine cluster in this process, anything else is an
    existing cluster's address (``ray://host:10001`` or ``auto``)."""
    try:
        import ray  # optional dependency: the 'ray' extra
    except ImportError:
        raise RuntimeError("--ray-address needs Ray: pip install 'lyapcert[ray]'") from None
    if not ray.is_initialized():
        if address == "local":
            ray.init(num_cpus=os.cpu_count() or 1, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    return ray


def run_ray(driver: Driver, tasks: list[BoxTask], address: str) -> None:
    """Solve every task (and the halves of split ones) as Ray tasks; merges into ``driver``."""
    ray = connect(address)
    remote = ray.remote(num_cpus=1)(_solve_remote)
    # progress callbacks and the stop event do not cross processes
    execution = dataclasses.replace(driver.options.execution, progress=None, ray_address=None, workers=1)
    options = dataclasses.replace(driver.options, execution=execution)
    problem_ref = ray.put(driver.problem)

    def submit(task: BoxTask) -> Any:
        return remote.remote(problem_ref, driver.condition, task, options, driver.cutoff(), driver.time_left())

    pending = [submit(t) for t in tasks]
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        for ref in done:
            children = driver.record(ray.get(ref))
            if driver.stop.is_set():
                for other in pending:
                    ray.cancel(other, force=True)
                    driver.skipped()
                pending = []
                break
            pending.extend(submit(c) for c in children)
