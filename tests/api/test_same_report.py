"""Issue 32 items 4 and 7 over HTTP with the real verifier: a job's progress moves through every condition
(positivity, decrease, the sublevel claim's invariance) and lists invariance; the service's report says what
the CLI's says (the race of the whole box against the faces included)."""

from __future__ import annotations

import dataclasses
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from api.jobs.store import JobStore
from api.workers.tasks import TaskSpec, compress_certificate

ROOT = Path(__file__).resolve().parents[2]
WINNER = re.compile(r"(faces/slabs|whole box) (finished first|had the tighter bound)")
NUMBER = re.compile(r"-?\d+(\.\d+)?(e[-+]?\d+)?")


def body(name: str, **options: object) -> dict:
    return json.loads((ROOT / "checkpoints" / name).read_text()) | options


def same_words(message: str) -> str:
    """A message with its measured figures and the race's winner (timing) blanked out."""
    return NUMBER.sub("#", WINNER.sub("WINNER", message))


@pytest.mark.slow
def test_job_progress_moves_through_every_condition_and_lists_invariance(real_url):
    with httpx.Client(base_url=real_url, timeout=30) as http:
        response = http.post("/jobs", json=body("start_n2.json", time_limit_s=30))
        assert response.status_code == 202, response.text
        job = response.json()
        assert job["conditions"] == ["positivity", "decrease", "invariance"]
        seen: list[str] = []
        deadline = time.monotonic() + 120
        while job["status"] in ("queued", "running") and time.monotonic() < deadline:
            if job["progress"] is not None and (not seen or seen[-1] != job["progress"]["condition"]):
                seen.append(job["progress"]["condition"])
            time.sleep(0.02)
            job = http.get(f"/jobs/{job['id']}").json()
    assert job["status"] == "done", job
    assert list(job["result"]["conditions"]) == ["positivity", "decrease", "invariance"]
    assert job["conditions"] == ["positivity", "decrease", "invariance"]
    assert seen[:2] == ["positivity", "decrease"], seen  # decrease shown while it runs, not positivity's last
    assert job["progress"]["condition"] == "invariance", job["progress"]


def test_a_recovered_sublevel_job_keeps_its_invariance(tmp_path):
    store = JobStore(tmp_path / "jobs.sqlite3")
    spec = dataclasses.replace(TaskSpec(compress_certificate(b"{}"), ("positivity", "decrease"), "prove", 1.0, 1),
                               sublevel=True)
    record = store.create("a", spec)
    assert record.conditions == ["positivity", "decrease", "invariance"]
    assert store.spec(record) == spec and spec.options().claim.conditions == ("positivity", "decrease")


@pytest.mark.slow
def test_http_report_says_what_the_cli_says(real_url):
    """One report, one text: the positivity message over HTTP names the race as the CLI's does."""
    cli = subprocess.run([sys.executable, "-m", "verifier", "verify", "--json", "checkpoints/start_n1.json"],
                         capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert cli.returncode == 0, cli.stderr
    local = json.loads(cli.stdout)
    with httpx.Client(base_url=real_url, timeout=120) as http:
        response = http.post("/verify", json=body("start_n1.json"))
    assert response.status_code == 200, response.text
    remote = response.json()
    assert "raced the whole box against the faces" in remote["conditions"]["positivity"]["message"]
    for name in ("positivity", "decrease", "invariance"):
        assert same_words(remote["conditions"][name]["message"]) == same_words(local["conditions"][name]["message"])
    assert remote["region_of_attraction"]["start_claim"] == local["region_of_attraction"]["start_claim"]
