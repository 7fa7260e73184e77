"""The verifier as the trainer's oracle: over HTTP (the service) or in-process, same answers.

``Oracle.verify(cert)`` returns a ``VerifierAnswer``: the ``VerificationReport`` when the verifier
answered, else ``report=None`` and the reason.  Transient failures (connection refused or reset,
timeouts, HTTP 408/429/5xx) are retried with exponential back-off; a 4xx answer is the trainer's bug
and is not retried.  Nothing here ever turns a failure or an ``unknown`` into ``verified``: callers
use ``VerifierAnswer.verified``, true only for a report whose ``verified`` is true.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Protocol

import httpx

from trainer.config import TOKEN_ENV, TOKEN_ENV_DEPRECATED, TrainConfig
from verifier.model.certificate import Certificate
from verifier.options import Condition, VerifyOptions
from verifier.results import VerificationReport
from verifier.verify import verify_certificate

log = logging.getLogger(__name__)

RETRIABLE_STATUS = frozenset({408, 425, 429, 500, 502, 503, 504})


@dataclass(frozen=True)
class VerifierAnswer:
    """``report``: the verifier's answer, or None with ``error`` saying why; ``elapsed_s`` wall seconds,
    retries included; ``attempts`` calls made; ``transient``: for no answer, whether asking again later
    may help (an outage: unreachable, timed out, 5xx), not for a rejected request or a crash."""

    report: VerificationReport | None
    elapsed_s: float
    attempts: int = 1
    error: str = ""
    transient: bool = True

    @property
    def verified(self) -> bool:
        return self.report is not None and self.report.verified


class Oracle(Protocol):
    """Anything that verifies a certificate."""

    name: str

    def verify(self, cert: Certificate) -> VerifierAnswer: ...


@dataclass(frozen=True)
class RetryPolicy:
    """``retries`` extra attempts after the first, sleeping ``base_s * factor^k`` (at most ``max_s``)."""

    retries: int = 4
    base_s: float = 1.0
    factor: float = 2.0
    max_s: float = 30.0

    def delay(self, attempt: int) -> float:
        return min(self.max_s, self.base_s * self.factor**attempt)


class HttpOracle:
    """``POST {url}/verify`` with the certificate document plus ``conditions``, ``mode``, ``time_limit_s``."""

    name = "http"

    def __init__(
        self,
        url: str,
        conditions: tuple[Condition, ...] = ("positivity", "decrease"),
        mode: str = "worst",
        time_limit_s: float = 120.0,
        retry: RetryPolicy | None = None,
        connect_timeout_s: float = 5.0,
        token: str | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ):
        self.url = url.rstrip("/")
        self.headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.conditions = conditions
        self.mode = mode
        self.time_limit_s = time_limit_s
        self.retry = retry or RetryPolicy()
        self.connect_timeout_s = connect_timeout_s
        self._sleep = sleep

    def health_error(self) -> str | None:
        """Why no lyapcert service answers ``GET {url}/health`` (None: one does), asked once before the
        run starts: a dead port or a wrong path (``http://host:8000/api``) fails at once instead of
        pausing the run in its first verified episode.  A 5xx or a timeout counts as an answer (the
        service is there, busy or starting; the run's own back-off handles it)."""
        url = f"{self.url}/health"
        try:
            resp = httpx.get(url, headers=self.headers, timeout=httpx.Timeout(30.0, connect=self.connect_timeout_s))
        except httpx.TimeoutException:
            return None
        except httpx.HTTPError as exc:
            return f"no service answers GET {url} ({type(exc).__name__}: {exc})"
        if resp.status_code >= 500:
            return None
        if resp.status_code != 200:
            return f"GET {url} answered HTTP {resp.status_code}, not a lyapcert service's health"
        try:
            data = resp.json()
        except ValueError:
            data = None
        if not isinstance(data, dict) or "workers" not in data:
            return f"GET {url} answered something that is not a lyapcert service's health"
        return None

    def _body(self, cert: Certificate) -> dict:
        body = cert.model_dump(mode="json")
        body.pop("metadata", None)
        body.update(conditions=list(self.conditions), mode=self.mode, time_limit_s=self.time_limit_s)
        return body

    def verify(self, cert: Certificate) -> VerifierAnswer:
        # the server may take time_limit_s per condition, plus queueing and bounds
        read_timeout = self.time_limit_s * len(self.conditions) * 1.5 + 30.0
        timeout = httpx.Timeout(read_timeout, connect=self.connect_timeout_s)
        body = self._body(cert)
        start = time.monotonic()
        error = ""
        retry_after = 0.0
        for attempt in range(self.retry.retries + 1):
            if attempt:
                wait = max(self.retry.delay(attempt - 1), min(retry_after, self.retry.max_s))
                log.warning(
                    "verifier at %s: %s; retry %d/%d in %.1f s",
                    self.url,
                    error,
                    attempt,
                    self.retry.retries,
                    wait,
                )
                self._sleep(wait)
            try:
                resp = httpx.post(f"{self.url}/verify", json=body, headers=self.headers, timeout=timeout)
            except httpx.TimeoutException as exc:
                error = f"timed out ({type(exc).__name__})"
                continue
            except httpx.HTTPError as exc:
                error = f"unreachable ({type(exc).__name__}: {exc})"
                continue
            if resp.status_code == 200:
                try:
                    report = VerificationReport.model_validate(resp.json())
                except ValueError as exc:
                    error = f"answered something that is not a VerificationReport ({exc})"
                    continue
                return VerifierAnswer(report, time.monotonic() - start, attempt + 1)
            error = f"HTTP {resp.status_code}: {resp.text[:300]}"
            retry_after = _retry_after(resp.headers.get("Retry-After"))
            if resp.status_code not in RETRIABLE_STATUS:
                log.error("verifier rejected the certificate: %s", error)
                return VerifierAnswer(None, time.monotonic() - start, attempt + 1, error, transient=False)
        log.error("verifier at %s gave no answer after %d attempts: %s", self.url, self.retry.retries + 1, error)
        return VerifierAnswer(None, time.monotonic() - start, self.retry.retries + 1, error)


def _retry_after(value: str | None) -> float:
    """Seconds of a ``Retry-After`` header given in seconds (0 if absent or a date)."""
    try:
        return max(0.0, float(value)) if value else 0.0
    except ValueError:
        return 0.0


class InProcessOracle:
    """The same verifier, called in this process (``verifier.verify.verify_certificate``)."""

    name = "in-process"

    def __init__(
        self,
        conditions: tuple[Condition, ...] = ("positivity", "decrease"),
        mode: str = "worst",
        time_limit_s: float = 120.0,
        workers: int = 1,
    ):
        self.conditions = conditions
        self.mode = mode
        self.time_limit_s = time_limit_s
        self.workers = workers

    def verify(self, cert: Certificate) -> VerifierAnswer:
        options = VerifyOptions.of(
            conditions=self.conditions, mode=self.mode, time_limit_s=self.time_limit_s, workers=self.workers
        )
        start = time.monotonic()
        try:
            report = verify_certificate(cert, options)
        except Exception as exc:  # a verifier crash must not cost the training run
            log.exception("in-process verifier failed")
            return VerifierAnswer(None, time.monotonic() - start, 1, f"{type(exc).__name__}: {exc}", transient=False)
        return VerifierAnswer(report, time.monotonic() - start, 1)


def resolve_token(token: str | None, environ: Mapping[str, str]) -> str | None:
    """``token``, else ``$LYAPCERT_API_TOKEN`` (the service's name), else the deprecated ``$LYAPCERT_TOKEN``
    (with a warning)."""
    if token:
        return token
    if environ.get(TOKEN_ENV):
        return environ[TOKEN_ENV]
    if environ.get(TOKEN_ENV_DEPRECATED):
        log.warning("$%s is deprecated: set $%s (the service's name) instead", TOKEN_ENV_DEPRECATED, TOKEN_ENV)
        return environ[TOKEN_ENV_DEPRECATED]
    return None


def build_oracle(cfg: TrainConfig, environ: Mapping[str, str] | None = None) -> Oracle | None:
    """The oracle that ``cfg.oracle`` describes (None when ``cfg.verify`` is off): the service at
    ``verifier_url`` over HTTP, else the in-process verifier."""
    if not cfg.verify:
        return None
    oc = cfg.oracle
    if oc.verifier_url:
        return HttpOracle(
            oc.verifier_url,
            mode=oc.mode,
            time_limit_s=oc.time_limit_s,
            retry=RetryPolicy(retries=oc.retries),
            token=resolve_token(oc.token, os.environ if environ is None else environ),
        )
    return InProcessOracle(mode=oc.mode, time_limit_s=oc.time_limit_s, workers=oc.workers)


OUTAGE_FIRST_WAIT_S = 5.0
OUTAGE_MAX_WAIT_S = 60.0


def await_verifier(oracle: Oracle, cert: Certificate, answer: VerifierAnswer, budget_s: float,
                   sleep: Callable[[float], None], episode: int) -> VerifierAnswer:
    """Ask an unavailable verifier again with back-off (5 s doubling to 60 s) for up to ``budget_s``
    seconds (``--outage-wait-s``); the answer (or the last failure) with the whole wait in ``elapsed_s``.
    ``answer`` is the first, failed one; ``episode`` names the episode in the log."""
    waited, delay, elapsed, attempts = 0.0, OUTAGE_FIRST_WAIT_S, answer.elapsed_s, answer.attempts
    while waited < budget_s and answer.report is None and answer.transient:
        wait = min(delay, budget_s - waited)
        log.warning("episode %d: verifier unavailable (%s); asking again in %.0f s (waited %.0f of %.0f s)",
                    episode, answer.error, wait, waited, budget_s)
        sleep(wait)
        waited += wait
        delay = min(2.0 * delay, OUTAGE_MAX_WAIT_S)
        answer = oracle.verify(cert)
        elapsed += wait + answer.elapsed_s
        attempts += answer.attempts
    return replace(answer, elapsed_s=elapsed, attempts=attempts)
