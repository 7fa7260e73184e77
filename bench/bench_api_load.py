"""Load test of the verification service over loopback: many concurrent ``POST /verify`` on small
certificates, every answer checked against its known verdict; meanwhile ``GET /health`` is sampled to
show that the event loop stays responsive while every worker is busy.

Bounded: ``--requests`` in total, at most ``--concurrency`` in flight, and a hard ``--max-seconds`` after
which whatever is outstanding is abandoned (and reported); it starts its own server on 127.0.0.1 (an
ephemeral port, ``api.testing.serve``) unless ``--url`` points at one, and stops by itself.

The mix cycles through four certificates with known answers: V(x) = |x| for x+ = 0.5 x (verified) and
x+ = 2 x (violated), and the closed-form one-vehicle platoon case of ``verifier.model.known_cases`` (verified,
and its violated twin).  Baseline: the same mix through a plain process pool, no HTTP (the control).

    python bench/bench_api_load.py --requests 400 --concurrency 32 --workers 2 --output bench/results/api.md

``--full-queue`` measures memory and storage instead (issue 11): it fills every worker and the whole queue
with ``POST /jobs`` of large (about 3.9 MB) certificates on the stub verifier, sends ``--over`` more
concurrently (each must get 503), cancels everything, then runs ``--cycles`` submit-and-cancel rounds.  It
reports the server process's peak and current resident memory (``/proc/PID/status``: VmHWM, VmRSS), the
time to the 503s, ``/health`` latency meanwhile, ``GET``/``DELETE`` times of a large job, and the job
store's size on disk (the SQLite file with its WAL) per job::

    python bench/bench_api_load.py --full-queue --workers 2 --queue-size 8 --over 10 --cycles 10
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import multiprocessing
import os
import platform
import statistics
import sys
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import httpx

from api.testing import serve
from verifier.model.certificate_io import parse_certificate
from verifier.model.known_cases import platoon_case
from verifier.options import VerifyOptions

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling api_full_queue.py
from api_full_queue import FULL_QUEUE_HEADER, full_queue, full_queue_markdown  # noqa: E402

log = logging.getLogger("bench_api_load")


def _abs_certificate(a: float) -> dict[str, Any]:
    return {
        "system": {"kind": "linear", "A": [[a]], "B": [[0.0]]},
        "lyapunov": {"activation": {"negative_slope": 0.5},
                     "layers": [{"weight": [[1.0], [-1.0]]}, {"weight": [[2.0, 2.0]]}]},
        "controller": {"layers": [{"weight": [[0.0]]}]},
        "region": {"lower": [-1.0], "upper": [1.0]},
        "eps1": 0.01,
        "eps2": 0.01,
    }


def certificate_mix(stub: bool = False) -> list[tuple[str, dict[str, Any], bool]]:
    """``(name, document, expected verified)`` for the four certificates of the mix.  ``stub``: tell
    ``api.testing.stub_verify`` (through ``metadata.stub``) which verdict to return."""
    mix = [("abs-0.5", _abs_certificate(0.5), True), ("abs-2", _abs_certificate(2.0), False)]
    for holds in (True, False):
        case = platoon_case(1, holds)
        mix.append((case.name, case.certificate.model_dump(mode="json"), holds))
    if stub:
        for _, doc, expected in mix:
            verdict = {"stub": {"status": "verified" if expected else "violated"}}
            doc["metadata"] = (doc.get("metadata") or {}) | verdict
    return mix


def percentile(values: list[float], q: float) -> float:
    """The q-quantile (0..1) by linear interpolation; NaN for no values."""
    if not values:
        return float("nan")
    ordered = sorted(values)
    pos = q * (len(ordered) - 1)
    lo = int(pos)
    hi = min(lo + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (pos - lo)


def _solve_s(report: dict[str, Any]) -> float:
    """The verifier's own time for a report: the sum of its conditions' ``solve_time_s``."""
    return sum(c["solve_time_s"] for c in report["conditions"].values())


def _verify_document(doc: dict[str, Any]) -> tuple[bool, float]:
    from verifier.verify import verify_certificate

    report = verify_certificate(parse_certificate(doc), VerifyOptions.of(workers=1, threads=1, time_limit_s=60))
    return report.verified, _solve_s(report.model_dump(mode="json"))


def direct_pool_control(requests: int, workers: int) -> dict[str, Any]:
    """The control: the same mix through a plain ``ProcessPoolExecutor`` of ``workers`` processes, no
    HTTP, no service; gives the throughput the service could reach on this machine right now."""
    mix = certificate_mix()
    docs = [mix[i % len(mix)] for i in range(requests)]
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("forkserver")) as pool:
        list(pool.map(_verify_document, [doc for _, doc, _ in mix] * workers))  # warm up every process
        started = time.perf_counter()
        answers = list(pool.map(_verify_document, [doc for _, doc, _ in docs]))
        wall = time.perf_counter() - started
    wrong = sum(verified is not expected for (verified, _), (_, _, expected) in zip(answers, docs, strict=True))
    solve = [t for _, t in answers]
    return {"requests": requests, "wrong": wrong, "wall_s": wall, "throughput_rps": requests / wall,
            "solve_median_s": statistics.median(solve), "solve_mean_s": statistics.fmean(solve)}


async def run_load(
    url: str, requests: int, concurrency: int, max_seconds: float, token: str | None, stub: bool = False
) -> dict:
    mix = certificate_mix(stub)
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    limits = httpx.Limits(max_connections=concurrency + 2, max_keepalive_connections=concurrency + 2)
    latencies: list[float] = []
    solve_times: list[float] = []
    health: list[float] = []
    outcomes: Counter[str] = Counter()
    next_index = 0
    stop = asyncio.Event()

    async with httpx.AsyncClient(base_url=url, headers=headers, limits=limits, timeout=max_seconds) as client:

        async def one_client() -> None:
            nonlocal next_index
            while next_index < requests and not stop.is_set():
                i = next_index
                next_index += 1
                name, body, expected = mix[i % len(mix)]
                started = time.perf_counter()
                try:
                    response = await client.post("/verify", json=body)
                except httpx.HTTPError as exc:
                    outcomes[f"transport error {type(exc).__name__}"] += 1
                    continue
                elapsed = time.perf_counter() - started
                if response.status_code != 200:
                    outcomes[f"HTTP {response.status_code}"] += 1
                elif (report := response.json())["verified"] is not expected:
                    outcomes[f"wrong verdict ({name})"] += 1
                else:
                    outcomes["correct"] += 1
                    latencies.append(elapsed)
                    solve_times.append(_solve_s(report))

        async def sample_health() -> None:
            while not stop.is_set():
                started = time.perf_counter()
                with contextlib.suppress(httpx.HTTPError):
                    if (await client.get("/health")).status_code == 200:
                        health.append(time.perf_counter() - started)
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), 0.1)

        sampler = asyncio.create_task(sample_health())
        started = time.perf_counter()
        workers = [asyncio.create_task(one_client()) for _ in range(concurrency)]
        done, pending = await asyncio.wait(workers, timeout=max_seconds)
        stop.set()
        for task in pending:
            task.cancel()
        wall = time.perf_counter() - started
        await asyncio.gather(*pending, sampler, return_exceptions=True)

    answered = sum(outcomes.values())
    return {
        "requests": requests,
        "sent": min(next_index, requests),
        "answered": answered,
        "abandoned_at_time_limit": bool(pending),
        "outcomes": dict(outcomes),
        "wall_s": wall,
        "throughput_rps": answered / wall if wall > 0 else float("nan"),
        "latency_s": {q: percentile(latencies, p) for q, p in
                      (("p50", 0.5), ("p90", 0.9), ("p99", 0.99), ("max", 1.0))},
        "latency_mean_s": statistics.fmean(latencies) if latencies else float("nan"),
        "solve_median_s": statistics.median(solve_times) if solve_times else float("nan"),
        "solve_mean_s": statistics.fmean(solve_times) if solve_times else float("nan"),
        "health_s": {q: percentile(health, p) for q, p in (("p50", 0.5), ("p99", 0.99), ("max", 1.0))},
        "health_samples": len(health),
    }


def markdown(result: dict, args: argparse.Namespace, control: dict[str, Any] | None) -> str:
    lat, hl = result["latency_s"], result["health_s"]

    def ms(seconds: float) -> str:
        return f"{1000 * seconds:.0f}"

    others = ", ".join(f"{k}: {v}" for k, v in result["outcomes"].items() if k != "correct") or "none"
    lines = [
        "## API load test (`POST /verify` over loopback)",
        "",
        f"Command: `{' '.join(['python', 'bench/bench_api_load.py', *sys.argv[1:]])}`",
        "",
        f"Machine: {os.cpu_count()} cores shared with other jobs, Python {platform.python_version()}, "
        f"{platform.system()} {platform.machine()}.  Server: {args.workers} worker processes, one uvicorn "
        f"process on 127.0.0.1; client: httpx, {args.concurrency} requests in flight.  Mix, round-robin: "
        "V = |x| for x+ = 0.5x (verified) and x+ = 2x (violated), the closed-form 1-vehicle platoon case "
        "(verified) and its violated twin.  Every answer is checked against the known verdict.",
        "",
        "| run | requests | correct | other answers | wall s | throughput req/s | latency p50 ms | p90 ms "
        "| p99 ms | max ms | /health p50 ms | /health p99 ms |",
        "|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    if control is not None:
        lines.append(
            f"| control: ProcessPoolExecutor({args.workers}), no HTTP | {control['requests']} "
            f"| {control['requests'] - control['wrong']} | {control['wrong']} wrong | {control['wall_s']:.1f} "
            f"| {control['throughput_rps']:.1f} | - | - | - | - | - | - |"
        )
    lines += [
        f"| service: POST /verify, {args.workers} workers{' (stub verifier)' if args.stub else ''} "
        f"| {result['requests']} "
        f"| {result['outcomes'].get('correct', 0)} | {others} | {result['wall_s']:.1f} "
        f"| {result['throughput_rps']:.1f} | {ms(lat['p50'])} | {ms(lat['p90'])} | {ms(lat['p99'])} "
        f"| {ms(lat['max'])} | {ms(hl['p50'])} | {ms(hl['p99'])} |",
        "",
    ]
    if control is not None:
        lines += [
            f"Verifier time per certificate (the reports' `solve_time_s`): control median "
            f"{ms(control['solve_median_s'])} ms, mean {ms(control['solve_mean_s'])} ms; service median "
            f"{ms(result['solve_median_s'])} ms, mean {ms(result['solve_mean_s'])} ms.  Service / control throughput: "
            f"{result['throughput_rps'] / control['throughput_rps']:.2f}.  Latency includes queueing: "
            f"{args.concurrency} in flight on {args.workers} workers.",
            "",
        ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--requests", type=int, default=400)
    parser.add_argument("--concurrency", type=int, default=32)
    parser.add_argument("--workers", type=int, default=2, help="server worker processes (own server only)")
    parser.add_argument("--max-seconds", type=float, default=120.0, help="hard bound on the load phase")
    parser.add_argument("--url", help="an already running server (default: start one on 127.0.0.1)")
    parser.add_argument("--token", help="bearer token of --url")
    parser.add_argument("--control-requests", type=int, default=200, help="0 skips the no-HTTP control")
    parser.add_argument("--stub", action="store_true",
                        help="workers run api.testing:stub_verify (no solving): the service's own overhead")
    parser.add_argument("--full-queue", action="store_true",
                        help="measure memory and job-store size with a full queue of large jobs instead")
    parser.add_argument("--queue-size", type=int, default=8, help="--full-queue: the server's queue size")
    parser.add_argument("--over", type=int, default=10, help="--full-queue: concurrent over-capacity POSTs")
    parser.add_argument("--cycles", type=int, default=10, help="--full-queue: submit-and-cancel rounds")
    parser.add_argument("--body-bytes", type=int, default=3_900_000, help="--full-queue: certificate size")
    parser.add_argument("--label", default="this tree", help="--full-queue: the table row's label")
    parser.add_argument("--output", type=Path, help="write the markdown table here")
    parser.add_argument("--json", type=Path, help="write the raw numbers here")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    logging.getLogger("httpx").setLevel(logging.WARNING)

    if args.full_queue:
        result = full_queue(args.workers, args.queue_size, args.over, args.cycles, args.body_bytes)
        text = FULL_QUEUE_HEADER + "\n" + full_queue_markdown(result, args.label)
        log.info("\n%s", text)
        if args.output:
            args.output.write_text(text + "\n")
        if args.json:
            args.json.write_text(json.dumps(result, indent=1))
        return 0 if set(result["over_codes"]) == {503} else 1

    control = direct_pool_control(args.control_requests, args.workers) if args.control_requests else None
    if args.url:
        result = asyncio.run(
            run_load(args.url, args.requests, args.concurrency, args.max_seconds, args.token, args.stub)
        )
    else:
        settings = {"workers": args.workers, "queue_size": args.concurrency, "access_log": False,
                    "max_time_limit_s": 60}
        if args.stub:
            settings["verify_target"] = "api.testing:stub_verify"
        with serve(settings) as url:
            log.info("server at %s; %d requests, %d concurrent", url, args.requests, args.concurrency)
            result = asyncio.run(
                run_load(url, args.requests, args.concurrency, args.max_seconds, None, args.stub)
            )
    text = markdown(result, args, control)
    log.info("\n%s", text)
    if args.output:
        args.output.write_text(text)
    if args.json:
        args.json.write_text(json.dumps({"result": result, "control": control}, indent=1))
    ok = result["outcomes"].get("correct", 0) == result["requests"] and not (control and control["wrong"])
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
