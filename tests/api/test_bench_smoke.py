"""The load test script still runs end to end (tiny: 8 requests, real verifier when available)."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_bench_api_load_runs(tmp_path):
    args = ["--requests", "8", "--concurrency", "4", "--workers", "1", "--control-requests", "0",
            "--max-seconds", "60", "--output", str(tmp_path / "api.md"), "--json", str(tmp_path / "api.json")]
    if importlib.util.find_spec("verifier.verify") is None:
        args.append("--stub")
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT)}  # this checkout's packages, not another editable install
    done = subprocess.run([sys.executable, "bench/bench_api_load.py", *args], cwd=REPO_ROOT, env=env,
                          capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    result = json.loads((tmp_path / "api.json").read_text())["result"]
    assert result["outcomes"] == {"correct": 8}
    assert "| service: POST /verify" in (tmp_path / "api.md").read_text()


@pytest.mark.slow
def test_bench_api_caps_runs(tmp_path):
    """The caps benchmark (issue 20) runs end to end on one refused class."""
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT)}
    done = subprocess.run([sys.executable, "bench/bench_api_caps.py", "--repeats", "1", "--only",
                           "refused: N=1000, W 2-8-8-8-8-1", "--json", str(tmp_path / "caps.json")],
                          cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=180, check=False)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    (row,) = json.loads((tmp_path / "caps.json").read_text())["rows"]
    assert row["statuses"] == ["422"] and row["peak_over_idle_mb"] < 200
