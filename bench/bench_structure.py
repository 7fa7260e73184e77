"""Before and after a restructuring: the same verdicts and `proven` statements, and the same speed.

Runs ``verify_certificate`` on every certificate in two checkouts, alternating (before, after, before,
...) so that both see the same load, ``--repeats`` times each with ``--workers`` threads, every run in a
fresh process (imports not timed).  Prints per certificate the median wall time of each, their ratio, and
whether the two reports agree once times are removed (statuses, bounds, points, `proven` statements,
region, messages), from one more run of each with one worker: with more, the monolithic race between
the whole box and its faces may end either way, and the reports with it.

    PYTHONPATH=. python bench/bench_structure.py --before /path/to/old/checkout --after . \\
        [--repeats 3] [--out bench/results/structure.md] [FILES ...]   (default: checkpoints/*.json)
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]

RUN = r"""
import importlib, json, sys, time
for name in ("verifier.model.certificate_io", "verifier.certificate_io", "verifier.certificate"):
    try:  # issue 35's subpackages, the flat layout, before issue 25 split the certificate module
        load_certificate = importlib.import_module(name).load_certificate
        break
    except ImportError:
        continue
from verifier.options import VerifyOptions
from verifier.verify import verify_certificate
cert = load_certificate(sys.argv[1])
t0, c0 = time.perf_counter(), time.process_time()
report = verify_certificate(cert, VerifyOptions.of(workers=int(sys.argv[2])))
wall, cpu = time.perf_counter() - t0, time.process_time() - c0
print(json.dumps({"wall_s": wall, "cpu_s": cpu, "report": report.json_data()}))
"""

TIMES = re.compile(r"\d+(\.\d+)? s\b|\d+ evaluations")


def timeless(value: Any) -> Any:
    """A report without its times (``solve_time_s``, ``time_s`` and durations inside messages)."""
    if isinstance(value, dict):
        return {k: timeless(v) for k, v in value.items() if k not in ("solve_time_s", "time_s")}
    if isinstance(value, list):
        return [timeless(v) for v in value]
    if isinstance(value, str):
        return TIMES.sub("T", value)
    return value


def run_once(checkout: Path, path: Path, workers: int) -> tuple[float, float, Any]:
    """One verification of ``path`` with the code of ``checkout``: (wall seconds, CPU seconds of all its
    threads, report without times)."""
    env = {**os.environ, "PYTHONPATH": str(checkout)}
    out = subprocess.run([sys.executable, "-c", RUN, str(path), str(workers)], cwd=checkout, env=env,
                         capture_output=True, text=True, check=True)
    data = json.loads(out.stdout.strip().splitlines()[-1])
    return float(data["wall_s"]), float(data["cpu_s"]), timeless(data["report"])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("files", nargs="*", help="certificates (default: checkpoints/*.json of --after)")
    p.add_argument("--before", type=Path, required=True, help="the checkout before the change")
    p.add_argument("--after", type=Path, default=ROOT, help="the checkout after the change (default: this one)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--workers", type=int, default=2, help="threads per verification (the CI machine has 2)")
    p.add_argument("--out", type=Path, help="also write the table (markdown) here")
    args = p.parse_args(argv)
    before, after = args.before.resolve(), args.after.resolve()
    files = [Path(f).resolve() for f in args.files] or sorted((after / "checkpoints").glob("*.json"))
    rows = ["| certificate | wall before [s] | wall after [s] | ratio | CPU before [s] | CPU after [s] | ratio "
            "| same report |", "|---|---|---|---|---|---|---|---|"]
    started = time.perf_counter()
    load = os.getloadavg()[0]
    ratios = []
    for path in files:
        wall: dict[str, list[float]] = {"before": [], "after": []}
        cpu: dict[str, list[float]] = {"before": [], "after": []}
        reports: dict[str, Any] = {}
        for _ in range(args.repeats):
            for name, checkout in (("before", before), ("after", after)):
                w, c, _ = run_once(checkout, path, args.workers)
                wall[name].append(w)
                cpu[name].append(c)
        for name, checkout in (("before", before), ("after", after)):
            reports[name] = run_once(checkout, path, 1)[2]
        b, a = statistics.median(wall["before"]), statistics.median(wall["after"])
        cb, ca = statistics.median(cpu["before"]), statistics.median(cpu["after"])
        ratios.append(a / b)
        same = "yes" if reports["before"] == reports["after"] else "**no**"
        rows.append(f"| `{path.name}` | {b:.1f} | {a:.1f} | {a / b:.2f} | {cb:.1f} | {ca:.1f} | {ca / cb:.2f} "
                    f"| {same} |")
        print(rows[-1], flush=True)
    total = time.perf_counter() - started
    rows.append("")
    rows.append(f"Median of {args.repeats} per checkout, alternating, {args.workers} workers (reports compared from "
                f"one more run each with 1 worker); median wall ratio "
                f"{statistics.median(ratios):.2f}; load {load:.1f} at the start; {total:.0f} s in all.")
    print(rows[-1])
    if args.out:
        args.out.write_text("\n".join(rows) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
