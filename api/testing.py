"""Test helpers: a real server in a subprocess, and a stand-in verifier.

``serve`` is the stable entry point other test suites (the trainer's) use::

    from api.testing import serve

    with serve({"workers": 1, "max_time_limit_s": 10}) as url:   # e.g. "http://127.0.0.1:41873"
        httpx.post(f"{url}/verify", json=certificate_document)

It starts ``python -m api --host 127.0.0.1 --port 0`` (a real uvicorn on an ephemeral loopback port),
waits until ``GET /health`` answers 200 and every worker is ready, yields the base URL (no trailing
slash) and stops the server on exit (SIGTERM, then SIGKILL).

``settings_overrides`` maps ``api.settings.Settings`` field names to values (``{"token": "s3cret",
"workers": 1}``; a misspelt name raises ``KeyError``); they reach the server as ``LYAPCERT_API_*``
variables.  Unless given, ``db_path`` is a
fresh SQLite file in a temporary directory removed afterwards.  ``env`` adds or overrides environment
variables of the server process; ``LYAPCERT_API_*`` variables of the calling process are not passed on,
so a test sees only the settings it names.  The repository root is put on the server's ``PYTHONPATH``.
Raises ``RuntimeError`` (the server exited) or ``TimeoutError`` (not healthy within 60 s), with the end
of the server's log in the message.

``stub_verify`` (``verify_target="api.testing:stub_verify"``) stands in for the verifier where a test
needs a solve of known length or a failure on purpose; see its docstring.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import httpx

from api.settings import Settings, env_name, env_value

log = logging.getLogger(__name__)

REPO_ROOT = Path(__file__).resolve().parents[1]


class ServerProcess:
    """``python -m api`` in a subprocess on 127.0.0.1 (for tests that need the pid, a kill or a restart;
    most tests want ``serve``).  ``workdir`` holds the port file and the log (``server.log``)."""

    def __init__(
        self,
        workdir: str | Path,
        settings_overrides: Mapping[str, Any] | None = None,
        env: Mapping[str, str] | None = None,
    ):
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        overrides = dict(settings_overrides or {})
        unknown = set(overrides) - set(Settings.model_fields)
        if unknown:
            raise KeyError(f"unknown settings: {sorted(unknown)}; see api.settings.Settings")
        overrides.setdefault("db_path", self.workdir / "jobs.sqlite3")
        self.env = {k: v for k, v in os.environ.items() if not k.startswith("LYAPCERT_API_")}
        self.env.update({env_name(k): env_value(v) for k, v in overrides.items()})
        self.env["PYTHONPATH"] = os.pathsep.join(
            p for p in (str(REPO_ROOT), self.env.get("PYTHONPATH", "")) if p
        )
        self.env.update(env or {})
        self.workers = int(overrides.get("workers", Settings.model_fields["workers"].default))
        self.process: subprocess.Popen[bytes] | None = None
        self.url = ""

    @property
    def log_path(self) -> Path:
        return self.workdir / "server.log"

    @property
    def pid(self) -> int:
        assert self.process is not None
        return self.process.pid

    def log_tail(self, chars: int = 4000) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-chars:]
        except OSError:
            return ""

    def start(self, timeout_s: float = 60.0) -> str:
        """Start the server and wait until it is healthy with all workers ready; returns the base URL."""
        port_file = self.workdir / "port"
        port_file.unlink(missing_ok=True)
        with self.log_path.open("ab") as out:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "api", "--host", "127.0.0.1", "--port", "0", "--port-file", port_file],
                env=self.env,
                cwd=self.workdir,
                stdout=out,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        deadline = time.monotonic() + timeout_s
        with httpx.Client(timeout=2.0) as client:
            while time.monotonic() < deadline:
                if self.process.poll() is not None:
                    raise RuntimeError(
                        f"the server exited with code {self.process.returncode}:\n{self.log_tail()}"
                    )
                if not self.url and port_file.exists():
                    self.url = f"http://127.0.0.1:{int(port_file.read_text())}"
                if self.url:
                    with contextlib.suppress(httpx.HTTPError):
                        health = client.get(f"{self.url}/health")
                        if health.status_code == 200 and health.json()["ready"] >= self.workers:
                            return self.url
                time.sleep(0.05)
        self.kill()
        raise TimeoutError(f"the server did not become healthy in {timeout_s} s:\n{self.log_tail()}")

    def stop(self, timeout_s: float = 15.0) -> None:
        """SIGTERM (graceful: running jobs are left for the next server), then SIGKILL if it lingers."""
        if self.process is None or self.process.poll() is not None:
            return
        self.process.send_signal(signal.SIGTERM)
        try:
            self.process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            log.warning("server %d ignored SIGTERM; killing it", self.pid)
            self.kill()

    def kill(self) -> None:
        """SIGKILL the server process (its workers notice through their lifeline and exit)."""
        if self.process is not None and self.process.poll() is None:
            self.process.kill()
            self.process.wait(timeout=15)


@contextlib.contextmanager
def serve(
    settings_overrides: dict[str, Any] | None = None, env: dict[str, str] | None = None
) -> Iterator[str]:
    """Run a real server for the ``with`` block and yield its base URL (see the module docstring)."""
    with tempfile.TemporaryDirectory(prefix="lyapcert-api-") as workdir:
        server = ServerProcess(workdir, settings_overrides, env)
        try:
            yield server.start()
        finally:
            server.stop()


def stub_verify(cert: Any, options: Any) -> Any:
    """A stand-in for ``verifier.verify.verify_certificate`` driven by ``cert.metadata["stub"]``:

    * ``sleep_s`` (default 0): "solve" that long per condition, reporting progress every 0.05 s; a
      condition whose ``time_limit_s`` runs out first ends ``unknown`` (``ignore_time_limit: true`` keeps
      sleeping, to exercise the server's deadline);
    * ``status`` (default ``verified``): the status of every condition that finishes;
    * ``crash: true`` kills the worker process; ``raise: "<message>"`` raises ``RuntimeError``.

    Each condition's ``message`` names the ``strategy`` option it was given.
    """
    from verifier.results import ConditionResult, Progress, Status, VerificationReport

    stub = (cert.metadata or {}).get("stub", {})
    if stub.get("crash"):
        os._exit(3)
    if stub.get("raise"):
        raise RuntimeError(str(stub["raise"]))
    sleep_s = float(stub.get("sleep_s", 0.0))
    status = Status(stub.get("status", "verified"))
    results = {}
    for condition in options.claim.conditions:
        start = time.monotonic()
        limit = None if stub.get("ignore_time_limit") else options.search.time_limit_s
        budget = sleep_s if limit is None else min(sleep_s, limit)
        nodes = 0
        while (elapsed := time.monotonic() - start) < budget:
            nodes += 1
            if options.execution.progress is not None:
                options.execution.progress(Progress(condition, elapsed, 1.0 / nodes, None, nodes))
            time.sleep(min(0.05, max(0.0, budget - elapsed)))
        finished = limit is None or sleep_s <= limit
        results[condition] = ConditionResult(
            status=status if finished else Status.UNKNOWN,
            max_violation=1.0 if status is Status.VIOLATED and finished else None,
            upper_bound=0.0 if status is Status.VERIFIED and finished else None,
            counterexample=[0.0] * cert.state_dim if status is Status.VIOLATED and finished else None,
            solve_time_s=time.monotonic() - start,
            mode=options.claim.mode,
            tolerance=options.claim.tolerance,
            message=f"stub verifier (strategy {options.search.strategy})",
        )
    return VerificationReport(
        verified=all(r.status is Status.VERIFIED for r in results.values()), conditions=results, solver="stub"
    )
