"""Regression tests for issue 20 (service hardening, second round), each against a real uvicorn on
127.0.0.1: caps from shapes, finite reports, the deadline's answer, one server per store, damaged stores
and the ``strategy`` option."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import random
import sqlite3
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from api.jobs.manager import JobManager
from api.jobs.store import JobStore
from api.settings import Settings
from api.testing import REPO_ROOT, ServerProcess
from api.web.schemas import neuron_count
from api.workers.pool_task import TaskOutcome
from api.workers.tasks import TaskSpec, compress_certificate
from verifier.model.certificate_io import certificate_to_json, load_certificate, parse_certificate
from verifier.model.known_cases import separable_case
from verifier.results import RegionOfAttraction, VerificationReport

STUB = {"verify_target": "api.testing:stub_verify", "access_log": False, "deadline_grace_s": 1, "workers": 1}
N100 = REPO_ROOT / "checkpoints" / "platoon_n100.json"
RSS_MARGIN_KB = 200 * 1024
"""Issue 20's done-when: a refused body leaves the server's peak RSS within 200 MB of idle."""


def separable_doc(vehicles: int, w: tuple[int, ...], h: tuple[int, ...] = (4,), seed: int = 0) -> dict[str, Any]:
    """A separable platoon certificate: W 2 -> w... -> 1 and h 2 -> h... -> 1 (random, bias-free), all c_i = 1,
    a linear controller, the box [-1, 1]^2N."""
    rng = random.Random(seed)

    def layers(widths: tuple[int, ...]) -> list[dict[str, Any]]:
        dims = [2, *widths, 1]
        return [{"weight": [[round(rng.uniform(-1, 1), 3) for _ in range(dims[k])] for _ in range(dims[k + 1])]}
                for k in range(len(dims) - 1)]

    return {
        "format": "lyapcert/v1",
        "system": {"kind": "platoon", "vehicles": vehicles, "dt": 0.1},
        "lyapunov": {"kind": "separable", "activation": {"kind": "leaky_relu", "negative_slope": 0.1},
                     "layers": layers(w), "weights": [1.0] * vehicles, "supply": {"layers": layers(h)}},
        "controller": {"layers": [{"weight": [[-1.0, -1.0]]}]},
        "region": {"lower": [-1.0] * (2 * vehicles), "upper": [1.0] * (2 * vehicles)},
        "eps1": 0.001, "eps2": 0.001,
    }


def n100_with(**lyapunov: Any) -> dict[str, Any]:
    doc = json.loads(N100.read_text())
    doc["lyapunov"] |= lyapunov
    return doc


def _kb(pid: int, key: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1])
    raise KeyError(key)


@pytest.fixture(scope="module")
def stub_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    """A stub-verifier server with the default caps (max_neurons 4096, bodies up to 4 MB); its log must
    hold no traceback when it has stopped."""
    server = ServerProcess(tmp_path_factory.mktemp("stub"), STUB)
    server.start()
    yield server
    server.stop()
    assert "Traceback" not in server.log_tail(1_000_000)


# -- 1 and 4: caps from shapes, before anything is built -------------------------------------------------


def test_neuron_count_reads_shapes():
    """N x W's hidden neurons + 2 x h's + N x pi's, for the committed 100-vehicle certificate and a network V."""
    count = neuron_count(load_certificate(N100))
    assert count.total == 100 * 4 + 2 * 4 and count.largest == "lyapunov.layers"
    huge = parse_certificate(separable_doc(1000, (64, 64)))
    assert neuron_count(huge).total == 1000 * 128 + 2 * 4  # counted without a 64000 x 64000 matrix
    net = load_certificate(REPO_ROOT / "checkpoints" / "platoon_n5.json")
    assert neuron_count(net).total == 40 + 5 * 16


@pytest.mark.parametrize(
    ("doc", "field"),
    [(lambda: separable_doc(1000, (8, 8, 8, 8)), "lyapunov.layers"),
     (lambda: separable_doc(1000, (8,) * 6), "lyapunov.layers"),
     (lambda: separable_doc(1000, (64, 64)), "lyapunov.layers"),
     (lambda: n100_with(supply={"layers": separable_doc(1, (4,), (3000,))["lyapunov"]["supply"]["layers"]}),
      "lyapunov.supply.layers")],
    ids=["N1000-W8x4", "N1000-W8x6", "N1000-W64x2", "n100-h3000"],
)
@pytest.mark.slow
def test_networks_over_the_cap_are_refused_from_their_shapes(stub_server, doc, field):
    """Issue 20 items 1 and 4: a 422 naming the field, the server's memory unmoved (within 200 MB), and
    /health answering at once afterwards; before: +1.6 GB, a 500 for W 64x2, h not counted at all."""
    idle = _kb(stub_server.pid, "VmRSS")
    with httpx.Client(base_url=stub_server.url, timeout=60) as http:
        response = http.post("/verify", json=doc())
        assert response.status_code == 422, response.text
        (error,) = response.json()["errors"]
        assert error["field"] == field and "at most 4096" in error["message"], error
        assert http.get("/health").status_code == 200
    assert _kb(stub_server.pid, "VmHWM") - idle < RSS_MARGIN_KB


@pytest.mark.slow
def test_a_large_refused_body_stays_within_the_memory_margin(stub_server):
    """A 3.9 MB separable body whose h has 180,000 hidden neurons: refused, peak RSS within 200 MB of idle."""
    idle = _kb(stub_server.pid, "VmRSS")
    doc = separable_doc(2, (4,))
    width = 180_000
    doc["lyapunov"]["supply"]["layers"] = [{"weight": [[0.5, -0.5]] * width}, {"weight": [[0.25] * width]}]
    body = json.dumps(doc).encode()
    assert 3_000_000 < len(body) < 4_000_000
    with httpx.Client(base_url=stub_server.url, timeout=60) as http:
        response = http.post("/jobs", content=body, headers={"content-type": "application/json"})
    assert response.status_code == 422 and response.json()["errors"][0]["field"] == "lyapunov.supply.layers"
    assert _kb(stub_server.pid, "VmHWM") - idle < RSS_MARGIN_KB


# -- 2: finite reports -------------------------------------------------------------------------------------


def test_report_json_data_has_no_infinity():
    report = VerificationReport(verified=False, conditions={}, region_of_attraction=RegionOfAttraction(
        rho=1.0, box_fraction=0.5, claim="c", decay_q=math.inf, vehicle_levels=[1.0, math.nan]))
    data = report.json_data()
    assert data["region_of_attraction"]["decay_q"] is None and data["region_of_attraction"]["vehicle_levels"] == [
        1.0, None]
    json.dumps(data, allow_nan=False)


@pytest.mark.slow
def test_cli_json_never_prints_infinity(tmp_path):
    """Issue 20 item 2: the 100-vehicle certificate with c_1 = 5e-324 (q_1 = c_2 / c_1 overflows)."""
    path = tmp_path / "n100_inf.json"
    path.write_text(json.dumps(n100_with(weights=[5e-324] + [1.0] * 99)))
    done = subprocess.run(
        [sys.executable, "-m", "verifier", "verify", "--json", "--workers", "1", "--threads", "1", str(path)],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=300, check=False,
    )
    out = done.stdout.strip().splitlines()[-1]
    assert "Infinity" not in out and "NaN" not in out
    json.loads(out, parse_constant=lambda c: pytest.fail(f"{c} in the CLI's JSON"))


@pytest.mark.slow
def test_overflowing_decay_answers_a_report_and_the_job_finishes(real_url, poll):
    """Issue 20 item 2: /verify answers 200 (was 500) and the job reaches done (was running for ever)."""
    doc = n100_with(weights=[5e-324] + [1.0] * 99)
    with httpx.Client(base_url=real_url, timeout=120) as http:
        response = http.post("/verify", json=doc | {"time_limit_s": 20})
        assert response.status_code == 200, response.text
        assert response.json()["verified"] is False
        job = http.post("/jobs", json=doc | {"time_limit_s": 20}).json()["id"]
        final = poll(lambda: (j := http.get(f"/jobs/{job}").json())["status"] not in ("queued", "running") and j,
                     timeout_s=120)
        assert final["status"] == "done" and final["result"]["verified"] is False, final
        assert http.get("/health").json()["busy"] == 0


def test_an_answer_that_cannot_be_stored_still_finishes_the_job(tmp_path):
    """The done callback: a report holding inf (not JSON) makes the job failed (damaged), never running."""
    store = JobStore(tmp_path / "jobs.sqlite3")
    spec = TaskSpec(compress_certificate(b"{}"), ("decrease",), "prove", 1.0, neurons=1)
    store.create("a", spec)
    store.mark_running("a")
    manager = JobManager(store, pool=None, settings=Settings())  # type: ignore[arg-type]
    manager._finished("a", TaskOutcome("done", report={"q": math.inf}))
    job = store.get("a")
    assert job is not None and job.status == "failed" and job.error["code"] == "damaged", job

    store.create("b", spec)
    store.close()  # the store cannot take even the failure: the manager still reports a final state
    manager._finished("b", TaskOutcome("done", report={"verified": True}))
    manager.store = JobStore(tmp_path / "jobs.sqlite3")
    assert manager.get("b").status == "failed"


# -- 3: the deadline answers a report ----------------------------------------------------------------------


@pytest.mark.slow
def test_a_solve_past_its_deadline_answers_an_unknown_report(stub_server, make_cert, poll):
    """Issue 20 item 3 (API side): was a 504 / a failed job; now status unknown, ran_out time_limit, and
    the upper bound the verifier's progress had proven."""
    body = make_cert(stub={"sleep_s": 30, "ignore_time_limit": True}) | {"time_limit_s": 0.2,
                                                                         "conditions": ["decrease"]}
    with httpx.Client(base_url=stub_server.url, timeout=60) as http:
        response = http.post("/verify", json=body)
        assert response.status_code == 200, response.text
        report = response.json()
        dec = report["conditions"]["decrease"]
        assert report["verified"] is False and dec["status"] == "unknown" and dec["ran_out"] == "time_limit"
        assert dec["upper_bound"] is not None and dec["upper_bound"] > 0 and "stopped by the server" in dec["message"]
        job = http.post("/jobs", json=body).json()["id"]
        final = poll(lambda: (j := http.get(f"/jobs/{job}").json())["status"] not in ("queued", "running") and j)
        assert final["status"] == "done" and final["result"]["conditions"]["decrease"]["status"] == "unknown"
        poll(lambda: (h := http.get("/health").json())["busy"] == 0 and h["ready"] == 1)


# -- 5: one server per store -------------------------------------------------------------------------------


def _start_fails(db: Path, workdir: Path) -> subprocess.CompletedProcess[str]:
    port_file = workdir / "port-b"
    env = {k: v for k, v in os.environ.items() if not k.startswith("LYAPCERT_API_")}
    env |= {"LYAPCERT_API_DB_PATH": str(db), "LYAPCERT_API_VERIFY_TARGET": "api.testing:stub_verify",
            "PYTHONPATH": os.pathsep.join([str(REPO_ROOT), env.get("PYTHONPATH", "")])}
    done = subprocess.run(
        [sys.executable, "-m", "api", "--host", "127.0.0.1", "--port", "0", "--port-file", str(port_file)],
        env=env, cwd=workdir, capture_output=True, text=True, timeout=60, check=False,
    )
    assert not port_file.exists()
    return done


def _one_line(done: subprocess.CompletedProcess[str], *needles: str) -> str:
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


@pytest.mark.slow
def test_a_second_server_on_the_same_store_exits_2(tmp_path, make_cert, poll):
    db = tmp_path / "jobs.sqlite3"
    first = ServerProcess(tmp_path / "a", STUB | {"db_path": db})
    url = first.start()
    try:
        with httpx.Client(base_url=url, timeout=30) as http:
            job = http.post("/jobs", json=make_cert(stub={"sleep_s": 30})).json()["id"]
            poll(lambda: http.get(f"/jobs/{job}").json()["status"] == "running")
            line = _one_line(_start_fails(db, tmp_path), str(db), "in use by another server", str(first.pid))
            assert "lock" in line
            assert http.get(f"/jobs/{job}").json()["status"] == "running"  # not re-queued by the second
            assert http.delete(f"/jobs/{job}").status_code == 200
    finally:
        first.kill()
    # the lock died with the first server: a new process takes it (as a second server's start does first)
    code = f"from api.jobs.store_file import lock_store; lock_store({str(db)!r})"
    taken = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True, text=True, timeout=60,
                           check=False)
    assert taken.returncode == 0 and taken.stderr == "", taken.stderr


# -- 6: a damaged store ------------------------------------------------------------------------------------


def _store_with_jobs(db: Path) -> None:
    store = JobStore(db)
    for i in range(40):  # a few pages of rows
        store.create(f"{i:032x}", TaskSpec(compress_certificate(b"{}" * 200), ("decrease",), "prove", 1.0, 1))
        store.finish(f"{i:032x}", "done", result={"verified": True, "padding": "x" * 400})
    store.close()


def _edit(db: Path, sql: str) -> None:
    with sqlite3.connect(db) as conn:
        conn.execute(sql)
    conn.close()


@pytest.mark.parametrize("damage", ["pages-0xff", "invalid-json", "unknown-status"])
def test_a_damaged_store_is_one_line_and_exit_2(tmp_path, damage, main_exit_2):
    db = tmp_path / "jobs.sqlite3"
    _store_with_jobs(db)
    if damage == "pages-0xff":
        data = bytearray(db.read_bytes())
        page = int.from_bytes(data[16:18], "big")
        data[page:] = b"\xff" * (len(data) - page)
        db.write_bytes(bytes(data))
    elif damage == "invalid-json":
        _edit(db, f"UPDATE jobs SET result = '{{not json' WHERE id = '{7:032x}'")
    else:
        _edit(db, f"UPDATE jobs SET status = 'exploded' WHERE id = '{7:032x}'")
    line = main_exit_2(db, tmp_path)
    assert str(db) in line and "damaged" in line, line
    if damage != "pages-0xff":
        assert f"{7:032x}" in line


@pytest.mark.parametrize("edit", ["result = '{not json'", "status = 'exploded'", "conditions = '[1, 2]'",
                                  """error = '{"code": "weird", "message": "m"}'""",
                                  """progress = '{"condition": "decrease", "elapsed_s": "soon"}'"""])
def test_a_row_damaged_while_serving_reads_as_failed(stub_server, make_cert, poll, edit):
    """Each case damages the row of its own job in the shared server's store (``<workdir>/jobs.sqlite3``)."""
    db = stub_server.workdir / "jobs.sqlite3"
    with httpx.Client(base_url=stub_server.url, timeout=30) as http:
        job = http.post("/jobs", json=make_cert()).json()["id"]
        poll(lambda: http.get(f"/jobs/{job}").json()["status"] == "done")
        _edit(db, f"UPDATE jobs SET {edit} WHERE id = '{job}'")
        response = http.get(f"/jobs/{job}")
        assert response.status_code == 200, response.text
        view = response.json()
        assert view["status"] == "failed" and view["error"]["code"] == "damaged", view
        assert str(db) in view["error"]["message"]
        assert http.delete(f"/jobs/{job}").status_code == 409
        assert http.get("/health").status_code == 200
    assert "Traceback" not in stub_server.log_tail(1_000_000)


# -- strategy over HTTP ------------------------------------------------------------------------------------


@pytest.mark.parametrize(("strategy", "status"), [("monolithic", 200), ("auto", 200), ("bogus", 422), (3, 422)])
def test_strategy_is_validated_and_passed_on(stub_server, make_cert, strategy, status):
    with httpx.Client(base_url=stub_server.url, timeout=30) as http:
        response = http.post("/verify", json=make_cert() | {"strategy": strategy})
    assert response.status_code == status, response.text
    if status == 200:
        assert f"strategy {strategy}" in response.json()["conditions"]["decrease"]["message"]
    else:
        assert response.json()["errors"][0]["field"] == "strategy"


def test_compositional_needs_a_separable_v(stub_server, make_cert):
    with httpx.Client(base_url=stub_server.url, timeout=30) as http:
        response = http.post("/verify", json=make_cert() | {"strategy": "compositional"})
    assert response.status_code == 422 and response.json()["errors"][0]["field"] == "strategy", response.text


@pytest.mark.slow
def test_monolithic_cross_check_over_http(real_url):
    """The cross-check of the compositional proof, available to service users: the same verdict."""
    cert = json.loads(certificate_to_json(separable_case(3, "holds").certificate))
    with httpx.Client(base_url=real_url, timeout=120) as http:
        reports = {s: http.post("/verify", json=cert | {"strategy": s, "time_limit_s": 20}).json()
                   for s in ("monolithic", "compositional")}
    assert {s: (r["strategy"], r["verified"]) for s, r in reports.items()} == {
        "monolithic": ("monolithic", True), "compositional": ("compositional", True)}


def test_recovered_jobs_keep_their_strategy(tmp_path):
    store = JobStore(tmp_path / "jobs.sqlite3")
    spec = dataclasses.replace(TaskSpec(compress_certificate(b"{}"), ("decrease",), "prove", 1.0, 1),
                               strategy="monolithic")
    record = store.create("a", spec)
    assert store.spec(record) == spec and spec.options().search.strategy == "monolithic"


def _children(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True, check=False)
    return [int(p) for p in out.stdout.split()]


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ", 1)[1][0] != "Z"
    except (FileNotFoundError, IndexError):
        return False


@pytest.mark.slow
def test_parser_processes_take_large_bodies_and_die_with_the_server(tmp_path, make_cert, poll):
    """A body over 64 kB is validated in a parser process (the answer is the same 422 naming the field);
    after the server is killed with SIGKILL its parser processes exit too."""
    server = ServerProcess(tmp_path, STUB | {"max_neurons": 64})
    url = server.start()
    try:
        with httpx.Client(base_url=url, timeout=60) as http:
            workers = set(http.get("/health").json()["worker_pids"])
            padded = make_cert(metadata={"padding": [0.001 * i for i in range(20_000)]})
            assert http.post("/verify", json=padded).json()["verified"] is True
            too_big = separable_doc(40, (8,)) | {"metadata": {"padding": [0.5] * 20_000}}
            response = http.post("/verify", json=too_big)
            assert response.status_code == 422 and response.json()["errors"][0]["field"] == "lyapunov.layers"
            forkservers = _children(server.pid)
            parsers = [p for f in forkservers for p in _children(f) if p not in workers]
            assert parsers, "no parser process"
    finally:
        server.kill()
    poll(lambda: not any(_alive(p) for p in parsers), timeout_s=30)
