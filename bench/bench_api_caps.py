"""Memory and time of the service per request class (issue 20): bodies the caps refuse against a normal
verify.  For each class it starts a fresh server on 127.0.0.1 (``api.testing.ServerProcess``: an
ephemeral port, the default caps, one worker), reads the server process's idle resident memory, sends
``--repeats`` requests one after the other while another thread samples ``GET /health`` every 50 ms, and
reports the server's peak resident memory over idle (``/proc/PID/status``: VmHWM - VmRSS at idle), the
median time to the answer and the slowest ``/health`` meanwhile.  Memory is the server process's only
(the workers are other processes).  Bounded: a fixed number of requests per class, loopback only.

Classes: the refused bodies of issue 20 (a 1000-vehicle separable V with W 2->8->8->8->8->1, the same
with W 2->64->64->1, the committed 100-vehicle certificate with a 3000-neuron supply network h, and a
3.9 MB separable body whose h has 180,000 hidden neurons), and a normal verify of
``checkpoints/platoon_n100.json`` (real verifier, compositional)::

    python bench/bench_api_caps.py --repeats 5 --output bench/results/api_caps.md

Run it with ``PYTHONPATH`` pointing at another checkout to measure that tree's server (the script only
needs ``api.testing`` from it).
"""

from __future__ import annotations

import argparse
import json
import logging
import platform
import random
import statistics
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx

from api.testing import REPO_ROOT, ServerProcess

log = logging.getLogger("bench_api_caps")

N100 = REPO_ROOT / "checkpoints" / "platoon_n100.json"
HEALTH_EVERY_S = 0.05


def _layers(rng: random.Random, widths: tuple[int, ...]) -> list[dict[str, Any]]:
    dims = [2, *widths, 1]
    return [{"weight": [[round(rng.uniform(-1, 1), 3) for _ in range(dims[k])] for _ in range(dims[k + 1])]}
            for k in range(len(dims) - 1)]


def separable_body(vehicles: int, w: tuple[int, ...], h: tuple[int, ...] = (4,)) -> dict[str, Any]:
    """A separable platoon certificate, all c_i = 1, random bias-free W and h (seed 0)."""
    rng = random.Random(0)
    return {
        "format": "lyapcert/v1",
        "system": {"kind": "platoon", "vehicles": vehicles, "dt": 0.1},
        "lyapunov": {"kind": "separable", "activation": {"kind": "leaky_relu", "negative_slope": 0.1},
                     "layers": _layers(rng, w), "weights": [1.0] * vehicles, "supply": {"layers": _layers(rng, h)}},
        "controller": {"layers": [{"weight": [[-1.0, -1.0]]}]},
        "region": {"lower": [-1.0] * (2 * vehicles), "upper": [1.0] * (2 * vehicles)},
        "eps1": 0.001, "eps2": 0.001,
    }


def _n100_h3000() -> dict[str, Any]:
    doc = json.loads(N100.read_text())
    doc["lyapunov"]["supply"] = {"layers": _layers(random.Random(0), (3000,))}
    return doc


def _wide_h() -> dict[str, Any]:
    doc = separable_body(2, (4,))
    width = 180_000
    doc["lyapunov"]["supply"]["layers"] = [{"weight": [[0.5, -0.5]] * width}, {"weight": [[0.25] * width]}]
    return doc


CLASSES: dict[str, tuple[Callable[[], dict[str, Any]], str]] = {
    "refused: N=1000, W 2-8-8-8-8-1": (lambda: separable_body(1000, (8, 8, 8, 8)), "/verify"),
    "refused: N=1000, W 2-64-64-1": (lambda: separable_body(1000, (64, 64)), "/verify"),
    "refused: platoon_n100 + h 2-3000-1": (_n100_h3000, "/jobs"),
    "refused: 3.9 MB body, h 2-180000-1": (_wide_h, "/jobs"),
    "verify: platoon_n100.json": (lambda: json.loads(N100.read_text()), "/verify"),
}


def _kb(pid: int, key: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1])
    raise KeyError(key)


def _sample_health(url: str, stop: threading.Event, out: list[float]) -> None:
    with httpx.Client(base_url=url, timeout=60) as http:
        while not stop.is_set():
            started = time.perf_counter()
            try:
                http.get("/health")
            except httpx.HTTPError:  # the server died (the old tree on some bodies): stop sampling
                return
            out.append(time.perf_counter() - started)
            stop.wait(HEALTH_EVERY_S)


def measure(name: str, repeats: int, workdir: Path) -> dict[str, Any]:
    """One class on a fresh server: statuses, peak RSS over idle, times to the answer, /health."""
    make, endpoint = CLASSES[name]
    body = json.dumps(make()).encode()
    server = ServerProcess(workdir, {"workers": 1, "access_log": False, "log_level": "warning"})
    url = server.start()
    try:
        time.sleep(1.0)
        idle = _kb(server.pid, "VmRSS")
        health: list[float] = []
        stop = threading.Event()
        sampler = threading.Thread(target=_sample_health, args=(url, stop, health), daemon=True)
        sampler.start()
        times, statuses = [], []
        with httpx.Client(base_url=url, timeout=600) as http:
            for _ in range(repeats):
                started = time.perf_counter()
                try:
                    response = http.post(endpoint, content=body, headers={"content-type": "application/json"})
                except httpx.HTTPError as exc:
                    times.append(time.perf_counter() - started)
                    statuses.append(f"server died ({type(exc).__name__})")
                    break
                times.append(time.perf_counter() - started)
                statuses.append(response.status_code)
                if response.status_code == 202:  # an accepted job (the old tree): do not let it run
                    http.delete(f"/jobs/{response.json()['id']}")
        stop.set()
        sampler.join(timeout=60)
        alive = server.process is not None and server.process.poll() is None
        peak, after = (_kb(server.pid, "VmHWM"), _kb(server.pid, "VmRSS")) if alive else (idle, idle)
    finally:
        server.stop()
    return {
        "class": name, "body_bytes": len(body), "statuses": sorted(set(map(str, statuses))), "repeats": repeats,
        "idle_mb": idle / 1024, "peak_over_idle_mb": (peak - idle) / 1024, "after_over_idle_mb": (after - idle) / 1024,
        "answer_median_s": statistics.median(times), "answer_max_s": max(times),
        "health_max_s": max(health) if health else None, "health_samples": len(health),
    }


def markdown(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| request class | body | answer | server RSS idle (MB) | peak over idle (MB) | after, over idle (MB) | "
        "answer, median s | slowest | /health slowest s |",
        "|---|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        health = "-" if r["health_max_s"] is None else f"{r['health_max_s']:.3f}"
        lines.append(
            f"| {r['class']} | {r['body_bytes'] / 1000:.0f} kB | {', '.join(r['statuses'])} | "
            f"{r['idle_mb']:.0f} | {r['peak_over_idle_mb']:.1f} | {r['after_over_idle_mb']:.1f} | "
            f"{r['answer_median_s']:.3f} | {r['answer_max_s']:.3f} | {health} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=5, help="requests per class, one after the other")
    parser.add_argument("--only", action="append", choices=list(CLASSES), help="run only these classes")
    parser.add_argument("--output", type=Path, help="write the markdown table here")
    parser.add_argument("--json", type=Path, help="write the rows as JSON here")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    logging.getLogger("httpx").setLevel(logging.WARNING)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-api-caps-") as tmp:
        for i, name in enumerate(args.only or CLASSES):
            rows.append(measure(name, args.repeats, Path(tmp) / str(i)))
            log.info("%s", rows[-1])
    table = markdown(rows)
    print(f"# {platform.python_version()} {platform.machine()}, server code from {REPO_ROOT}\n\n{table}")
    if args.output:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(table + "\n")
    if args.json:
        args.json.write_text(json.dumps({"rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
