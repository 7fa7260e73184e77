"""The HTTP oracle: retries with back-off, never a failure recorded as verified."""

from __future__ import annotations

import json
import socket
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import httpx
import numpy as np
import pytest

from trainer.model.export import to_certificate
from trainer.model.models import ControllerNet, LyapunovNet
from trainer.run.oracle import HttpOracle, RetryPolicy
from verifier.model.certificate import Certificate
from verifier.results import ConditionResult, Status, VerificationReport


def _cert() -> Certificate:
    return to_certificate(
        LyapunovNet(2, 8, 0.1), ControllerNet(8, 0.1, False, 3.0), 1, 0.1, -np.ones(2), np.ones(2), 0.01, 0.01
    )


def _report(status: Status) -> dict:
    res = ConditionResult(status=status, solve_time_s=0.1, mode="worst", tolerance=1e-6)
    return VerificationReport(
        verified=status is Status.VERIFIED, conditions={"positivity": res, "decrease": res}
    ).model_dump(mode="json")


def closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Script:
    """Answers in order (status, body, delay_s); the last one repeats.  Records the request bodies."""

    def __init__(self, answers):
        self.answers = list(answers)
        self.bodies: list[dict] = []
        self.headers: list[dict] = []


@pytest.fixture
def scripted_server():
    servers = []

    def start(answers) -> tuple[str, _Script]:
        script = _Script(answers)

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):  # keep pytest's output clean
                pass

            def do_POST(self):
                body = self.rfile.read(int(self.headers["Content-Length"]))
                script.bodies.append(json.loads(body))
                script.headers.append(dict(self.headers))
                status, payload, delay = script.answers.pop(0) if len(script.answers) > 1 else script.answers[0]
                time.sleep(delay)
                data = json.dumps(payload).encode()
                try:
                    self.send_response(status)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(data)))
                    self.end_headers()
                    self.wfile.write(data)
                except OSError:
                    pass

        server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        server.daemon_threads = True
        threading.Thread(target=server.serve_forever, daemon=True).start()
        servers.append(server)
        return f"http://127.0.0.1:{server.server_address[1]}", script

    yield start
    for server in servers:
        server.shutdown()
        server.server_close()


def test_dead_verifier_is_retried_with_back_off_and_not_verified():
    sleeps: list[float] = []
    oracle = HttpOracle(
        f"http://127.0.0.1:{closed_port()}", retry=RetryPolicy(retries=3, base_s=0.5), sleep=sleeps.append
    )
    answer = oracle.verify(_cert())
    assert answer.report is None and not answer.verified
    assert answer.attempts == 4
    assert sleeps == [0.5, 1.0, 2.0]
    assert "unreachable" in answer.error


def test_transient_errors_are_retried_until_an_answer(scripted_server):
    url, script = scripted_server(
        [(503, {"detail": "busy"}, 0.0), (500, {"detail": "oops"}, 0.0), (200, _report(Status.VERIFIED), 0.0)]
    )
    sleeps: list[float] = []
    answer = HttpOracle(url, time_limit_s=7.0, sleep=sleeps.append, token="s3cret").verify(_cert())
    assert answer.verified and answer.attempts == 3 and len(sleeps) == 2
    body = script.bodies[-1]
    assert body["mode"] == "worst" and body["time_limit_s"] == 7.0
    assert body["conditions"] == ["positivity", "decrease"] and body["format"] == "lyapcert/v1"
    assert script.headers[-1]["Authorization"] == "Bearer s3cret"


def test_a_rejected_certificate_is_not_retried(scripted_server):
    url, script = scripted_server([(422, {"detail": "bad"}, 0.0)])
    answer = HttpOracle(url, sleep=lambda s: None).verify(_cert())
    assert answer.report is None and answer.attempts == 1 and "422" in answer.error
    assert len(script.bodies) == 1


def test_a_verifier_that_times_out_is_survived(scripted_server, monkeypatch):
    url, _ = scripted_server([(200, _report(Status.VERIFIED), 3.0)])
    real_post = httpx.post

    def short_post(*args, **kwargs):  # the oracle's own read timeout is minutes; 0.3 s here
        kwargs["timeout"] = httpx.Timeout(0.3)
        return real_post(*args, **kwargs)

    monkeypatch.setattr(httpx, "post", short_post)
    oracle = HttpOracle(url, retry=RetryPolicy(retries=1, base_s=0.0), sleep=lambda s: None)
    answer = oracle.verify(_cert())
    assert answer.report is None and answer.attempts == 2 and "timed out" in answer.error


def test_unknown_answer_is_not_verified(scripted_server):
    url, _ = scripted_server([(200, _report(Status.UNKNOWN), 0.0)])
    answer = HttpOracle(url, sleep=lambda s: None).verify(_cert())
    assert answer.report is not None and not answer.verified
