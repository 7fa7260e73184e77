"""What a task is, shared by the HTTP layer, the pool, the worker and the job store.

A ``TaskSpec`` holds one compact copy of a validated request: the certificate as zlib-compressed canonical
JSON (``Certificate.model_dump_json``; floats round-trip exactly) and the request's options.  Nothing here
holds parsed models, so a queued job costs about the compressed size of its certificate.
"""

from __future__ import annotations

import json
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from verifier.kinds import Check
from verifier.options import Condition, Mode, ProgressCallback, Strategy, VerifyOptions
from verifier.results import ConditionResult, Progress, Status, VerificationReport

COMPRESSION_LEVEL = 1
"""zlib level for stored certificates: level 1 is several times faster than the default for most of the
size gain on weight matrices."""

SOLVE_THREADS = 2
"""Threads per solve: two, so that a solve runs the verifier's race of the whole box against the faces as the
CLI does on the 2-core machine (and reports the same text: issue 32 item 7); one HiGHS thread each."""


def compress_certificate(certificate_json: bytes) -> bytes:
    """The stored form of a certificate's JSON text."""
    return zlib.compress(certificate_json, COMPRESSION_LEVEL)


@dataclass(frozen=True)
class TaskSpec:
    """One verification to run.  ``certificate`` is the validated certificate as zlib-compressed JSON
    (``compress_certificate``); ``neurons`` is its hidden-neuron count as the server's cap counts it (V
    plus the controller once per copy in the loop: ``api.web.schemas.neuron_count``), kept so limits can be
    checked again without parsing; ``strategy`` is the request's (``VerifyOptions.search.strategy``);
    ``sublevel``: the certificate has the sublevel claim."""

    certificate: bytes
    conditions: tuple[Condition, ...]
    mode: Mode
    time_limit_s: float
    neurons: int
    ray_address: str | None = None
    strategy: Strategy = "auto"
    sublevel: bool = False

    @property
    def checks(self) -> tuple[Check, ...]:
        """What the report will hold: the conditions, and the invariance the sublevel claim (``sublevel``)
        checks with the decrease (``verifier.claims.sublevel``)."""
        extra: tuple[Check, ...] = ("invariance",) if self.sublevel and "decrease" in self.conditions else ()
        return (*self.conditions, *extra)

    def document(self) -> dict[str, Any]:
        """The certificate as JSON data (decompressed and decoded; validate it with ``parse_certificate``)."""
        return json.loads(zlib.decompress(self.certificate))

    def options(self, progress: ProgressCallback | None = None) -> VerifyOptions:
        """The verifier options: in-process, ``SOLVE_THREADS`` threads of one HiGHS thread each (the pool
        provides the parallelism across solves), or the sub-problems on the server's Ray cluster when one
        is configured."""
        return VerifyOptions.of(
            conditions=self.conditions,
            mode=self.mode,
            time_limit_s=self.time_limit_s,
            workers=SOLVE_THREADS,
            threads=1,
            progress=progress,
            ray_address=self.ray_address,
            strategy=self.strategy,
        )

    def wall_budget_s(self, grace_s: float) -> float:
        """Seconds after which the parent kills the solve: the time limit for each condition and one more
        for the region-of-attraction estimate that follows a full proof, plus ``grace_s``."""
        return self.time_limit_s * (len(self.conditions) + 1) + grace_s


ErrorCode = Literal[
    "invalid", "unavailable", "internal", "crashed", "deadline", "shutdown", "interrupted", "damaged"
]
"""Why a task failed:

* ``invalid``: the verifier (or, for a recovered job, the server's current limits) rejected the input;
  ``errors`` names the fields;
* ``unavailable``: the verifier could not be loaded;
* ``internal``: a bug in the verifier or the service;
* ``crashed``: the worker process died during the solve;
* ``deadline``: the solve ran past its time limits plus the grace and was killed (written by servers
  before issue 20; such a solve now ends ``done`` with an ``unknown`` report: ``deadline_report``);
* ``shutdown``: the server stopped (a job is then left for the next server);
* ``interrupted``: a job was running when the server stopped on its last allowed attempt;
* ``damaged``: the job's row in the store does not decode, or its answer could not be stored.
"""


@dataclass(frozen=True)
class TaskError:
    """Why a task failed (``code``: see ``ErrorCode``); ``errors`` are ``(field, message)`` pairs."""

    code: ErrorCode
    message: str
    errors: list[tuple[str, str]] = field(default_factory=list)


def deadline_report(spec: TaskSpec, progress: Mapping[str, Progress], budget_s: float) -> dict[str, Any]:
    """The answer of a solve the pool stopped at its wall-clock budget (``TaskSpec.wall_budget_s``: the
    verifier ran past its own time limits), as JSON data: not verified, every requested condition
    ``unknown`` with ``ran_out: "time_limit"``, and what the verifier's last progress report for it had
    proven: ``upper_bound`` is its ``best_bound``, an upper bound on the violation valid for the whole
    condition (V's units), or None.  No point is reported, so a violation confirmed before the stop is
    only named in ``message``; ``tolerance`` is the relative one (``scale`` 1: V's scale is not known
    here)."""
    tolerance = spec.options().claim.tolerance
    results: dict[str, ConditionResult] = {}
    for condition in spec.checks:
        seen = progress.get(condition)
        proven = "nothing is proven" if seen is None or seen.best_bound is None else (
            f"the violation is proven <= {seen.best_bound:.6g} (V's units)")
        if seen is not None and seen.best_violation is not None and seen.best_violation > 0:
            proven += f"; a violation of {seen.best_violation:.6g} was confirmed before the stop (point lost)"
        results[condition] = ConditionResult(
            status=Status.UNKNOWN,
            upper_bound=None if seen is None else seen.best_bound,
            solve_time_s=0.0 if seen is None else seen.elapsed_s,
            mode=spec.mode,
            tolerance=tolerance,
            nodes=0 if seen is None else seen.nodes,
            ran_out="time_limit",
            message=f"stopped by the server {budget_s:g} s after the start (time_limit_s x (conditions + 1) + "
                    f"deadline_grace_s): the verifier ran past its time limit; {proven}",
        )
    separable = spec.strategy != "monolithic" and spec.document()["lyapunov"].get("kind") == "separable"
    return VerificationReport(
        verified=False, conditions=results, strategy="compositional" if separable else "monolithic"
    ).json_data()
