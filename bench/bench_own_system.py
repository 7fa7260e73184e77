"""Algorithm 1 on own linear systems (issue 33): ``python -m trainer --system SYSTEM.json`` from scratch, timed.

``python bench/bench_own_system.py [--init linear|random] [--timeout S] [SYSTEM.json ...]`` (default: the two
systems of ``examples/``) runs the trainer on each file in a fresh run directory, then re-checks the
written ``checkpoint.json`` with ``python -m verifier verify --json`` (a separate process) and writes
``bench/results/own_system_{init}.{json,md}``: wall seconds of the whole command (imports included), the
trainer's own episode count and training seconds (its last line), the certified box scale and the
verifier's verdict on the checkpoint, with the machine's load average before the run.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SYSTEMS = [ROOT / "examples" / "pendulum_system.json", ROOT / "examples" / "coupled3_system.json"]
SUMMARY = re.compile(r"(\d+) episodes, ([\d.]+) s: (certified box scale ([\d.]+)|no certificate)")


def run_one(system: Path, init: str, timeout: float, workdir: Path) -> dict:
    out = workdir / system.stem
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    try:
        done = subprocess.run([sys.executable, "-m", "trainer", "--system", str(system), "--out", str(out), "--init",
                               init, "--quiet"], capture_output=True, text=True, timeout=timeout, cwd=ROOT)
        code, err = done.returncode, done.stderr
    except subprocess.TimeoutExpired as exc:
        code, err = None, (exc.stderr or b"").decode() if isinstance(exc.stderr, bytes) else (exc.stderr or "")
    wall = time.perf_counter() - t0
    found = SUMMARY.search(err or "")
    row = {"system": system.name, "init": init, "exit": code, "wall_s": round(wall, 1), "load_before": load,
           "episodes": int(found.group(1)) if found else None,
           "train_s": float(found.group(2)) if found else None,
           "certified_scale": float(found.group(4)) if found and found.group(4) else 0.0, "verifier": None}
    checkpoint = out / "checkpoint.json"
    if checkpoint.is_file():
        check = subprocess.run([sys.executable, "-m", "verifier", "verify", str(checkpoint), "--json", "--quiet"],
                               capture_output=True, text=True, timeout=600, cwd=ROOT)
        report = json.loads(check.stdout)
        row["verifier"] = "verified" if report.get("verified") else "not verified"
        row["checkpoint_box_upper"] = json.loads(checkpoint.read_text())["region"]["upper"]
    return row


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("systems", nargs="*", type=Path, default=SYSTEMS)
    parser.add_argument("--init", choices=("linear", "random"), default="linear")
    parser.add_argument("--timeout", type=float, default=300.0, help="seconds per run (the issue's bar: 5 min)")
    args = parser.parse_args()
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT).stdout
    with tempfile.TemporaryDirectory(prefix="own-system-") as tmp:
        rows = [run_one(s, args.init, args.timeout, Path(tmp)) for s in args.systems]
    results = ROOT / "bench" / "results"
    (results / f"own_system_{args.init}.json").write_text(json.dumps({"commit": commit.strip(), "rows": rows},
                                                                      indent=1))
    lines = ["| system | init | exit | wall s | episodes | training s | certified scale | verifier on checkpoint "
             "| load before |", "|---|---|---|---|---|---|---|---|---|"]
    lines += [f"| {r['system']} | {r['init']} | {r['exit']} | {r['wall_s']} | {r['episodes']} | {r['train_s']} | "
              f"{r['certified_scale']} | {r['verifier']} | {r['load_before']:.1f} |" for r in rows]
    (results / f"own_system_{args.init}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
