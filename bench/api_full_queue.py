"""``bench/bench_api_load.py --full-queue`` (issue 11): the service's memory and job-store size with every
worker and the whole queue full of large (about 3.9 MB) certificates on the stub verifier, the over-capacity
answers (each must be 503), then submit-and-cancel rounds (the module docstring of ``bench_api_load``)."""

from __future__ import annotations

import json
import random
import statistics
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import httpx

from api.testing import ServerProcess


def large_certificate(target_bytes: int, sleep_s: float, seed: int = 0) -> bytes:
    """A valid certificate of about ``target_bytes`` of JSON: x+ = 0.5 x in 2-D, V a leaky-ReLU network
    2 -> H -> H -> 1 with random one-decimal weights (``-0.3, ``: about 5.5 bytes per number, so many numbers
    per byte, the costly case for a parser), and ``metadata.stub`` asking ``api.testing.stub_verify`` to
    "solve" for ``sleep_s`` seconds."""
    rng = random.Random(seed)
    width = max(2, int((target_bytes / 5.5) ** 0.5))

    def matrix(rows: int, cols: int) -> list[list[float]]:
        return [[round(rng.uniform(-1.0, 1.0), 1) for _ in range(cols)] for _ in range(rows)]

    doc = {
        "format": "lyapcert/v1",
        "system": {"kind": "linear", "A": [[0.5, 0.0], [0.0, 0.5]], "B": [[0.0], [0.0]]},
        "lyapunov": {"activation": {"kind": "leaky_relu", "negative_slope": 0.5},
                     "layers": [{"weight": matrix(width, 2)}, {"weight": matrix(width, width)},
                                {"weight": matrix(1, width)}]},
        "controller": {"layers": [{"weight": [[0.0, 0.0]]}]},
        "region": {"lower": [-1.0, -1.0], "upper": [1.0, 1.0]},
        "eps1": 0.01,
        "eps2": 0.01,
        "metadata": {"stub": {"sleep_s": sleep_s}},
    }
    return json.dumps(doc).encode()


def _proc_memory_mb(pid: int) -> dict[str, float]:
    """Peak (VmHWM) and current (VmRSS) resident memory of a process, MB (Linux)."""
    fields = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmHWM", "VmRSS"):
            fields[key] = int(value.split()[0]) / 1024
    return fields


def _store_bytes(db_path: Path) -> int:
    """The job store on disk: the SQLite file plus its WAL (and shared-memory index)."""
    return sum(p.stat().st_size for p in db_path.parent.glob(db_path.name + "*") if p.is_file())


def full_queue(workers: int, queue_size: int, over: int, cycles: int, body_bytes: int) -> dict[str, Any]:
    """Fill the workers and the queue with large jobs, then overflow it (see the module docstring)."""
    body = large_certificate(body_bytes, sleep_s=600.0)
    headers = {"content-type": "application/json"}
    out: dict[str, Any] = {"body_bytes": len(body), "workers": workers, "queue_size": queue_size}
    with tempfile.TemporaryDirectory(prefix="lyapcert-bench-") as workdir:
        db_path = Path(workdir) / "jobs.sqlite3"
        settings = {"workers": workers, "queue_size": queue_size, "access_log": False, "max_time_limit_s": 600,
                    "verify_target": "api.testing:stub_verify", "max_body_bytes": 4_000_000,
                    "max_neurons": 100_000, "db_path": db_path}
        server = ServerProcess(workdir, settings)
        url = server.start()
        try:
            out["idle_mb"] = _proc_memory_mb(server.pid)
            out["store_empty_bytes"] = _store_bytes(db_path)
            with httpx.Client(base_url=url, timeout=300.0) as client:
                ids = []
                started = time.perf_counter()
                for _ in range(workers + queue_size):
                    response = client.post("/jobs", content=body, headers=headers)
                    response.raise_for_status()
                    ids.append(response.json()["id"])
                out["fill_s"] = time.perf_counter() - started
                while client.get("/health").json()["busy"] < workers:
                    time.sleep(0.05)
                out["full_mb"] = _proc_memory_mb(server.pid)
                out["store_full_bytes"] = _store_bytes(db_path)
                out["store_per_job_bytes"] = (out["store_full_bytes"] - out["store_empty_bytes"]) / len(ids)

                over_s: list[float] = []
                codes: Counter[int] = Counter()
                health_s: list[float] = []
                done = threading.Event()

                def overflow() -> None:
                    with httpx.Client(base_url=url, timeout=300.0) as own:
                        t0 = time.perf_counter()
                        codes[own.post("/jobs", content=body, headers=headers).status_code] += 1
                        over_s.append(time.perf_counter() - t0)

                def sample_health() -> None:
                    with httpx.Client(base_url=url, timeout=300.0) as own:
                        while not done.is_set():
                            t0 = time.perf_counter()
                            own.get("/health")
                            health_s.append(time.perf_counter() - t0)
                            time.sleep(0.05)

                sampler = threading.Thread(target=sample_health)
                sampler.start()
                threads = [threading.Thread(target=overflow) for _ in range(over)]
                for thread in threads:
                    thread.start()
                for thread in threads:
                    thread.join()
                done.set()
                sampler.join()
                out["over_codes"] = dict(codes)
                out["over_s"] = {"median": statistics.median(over_s), "max": max(over_s)}
                out["health_during_s"] = {"median": statistics.median(health_s), "max": max(health_s)}
                out["peak_mb"] = _proc_memory_mb(server.pid)

                t0 = time.perf_counter()
                client.get(f"/jobs/{ids[-1]}").raise_for_status()
                out["get_large_job_s"] = time.perf_counter() - t0
                cancel_s = []
                for job_id in ids:
                    t0 = time.perf_counter()
                    client.delete(f"/jobs/{job_id}").raise_for_status()
                    cancel_s.append(time.perf_counter() - t0)
                out["delete_s"] = {"median": statistics.median(cancel_s), "max": max(cancel_s)}
                time.sleep(2.0)
                out["after_cancel_mb"] = _proc_memory_mb(server.pid)
                out["store_after_cancel_bytes"] = _store_bytes(db_path)

                before_cycles = _store_bytes(db_path)
                for _ in range(cycles):
                    response = client.post("/jobs", content=body, headers=headers)
                    response.raise_for_status()
                    client.delete(f"/jobs/{response.json()['id']}").raise_for_status()
                out["cycles"] = cycles
                out["store_growth_per_cycle_bytes"] = (_store_bytes(db_path) - before_cycles) / max(cycles, 1)
                out["final_mb"] = _proc_memory_mb(server.pid)
        finally:
            server.stop()
    return out


def full_queue_markdown(r: dict[str, Any], label: str) -> str:
    """One table row of ``full_queue``'s numbers (MB = 2^20 bytes)."""
    mb = 1024 * 1024
    return (
        f"| {label} | {r['body_bytes'] / mb:.2f} | {r['workers']}+{r['queue_size']} | {r['idle_mb']['VmRSS']:.0f} "
        f"| {r['full_mb']['VmRSS']:.0f} | {r['peak_mb']['VmHWM']:.0f} | {r['after_cancel_mb']['VmRSS']:.0f} "
        f"| {r['final_mb']['VmRSS']:.0f} | {r['over_codes']} | {r['over_s']['median']:.2f} / {r['over_s']['max']:.2f} "
        f"| {r['health_during_s']['max']:.2f} | {r['get_large_job_s']:.3f} | {r['delete_s']['median']:.3f} "
        f"| {r['store_per_job_bytes'] / mb:.2f} | {r['store_after_cancel_bytes'] / mb:.2f} "
        f"| {r['store_growth_per_cycle_bytes'] / mb:.2f} |"
    )


FULL_QUEUE_HEADER = (
    "| run | body MB | workers+queue | idle RSS MB | full RSS MB | peak RSS MB | RSS after cancel MB "
    "| RSS after cycles MB | over-capacity answers | to 503 median / max s | /health max s | GET job s "
    "| DELETE median s | store MB per queued job | store MB after cancel | store MB per submit+cancel |\n"
    "|---|---:|---|---:|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|"
)
