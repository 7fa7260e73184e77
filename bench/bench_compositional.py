"""Compositional against monolithic proofs of the same separable certificate, against N.

The family is ``checkpoints/platoon_n100.json``'s (W, h, pi) on the paper's box, with weights for each N
(``trainer.separable.weights_from_decays`` on its certified decays; eps1 at half the positivity limit).
Each N is proven by ``python -m verifier verify --json`` as a subprocess (wall time, median of
``--repeats`` runs), first compositionally (the default), then with ``--strategy monolithic`` under
``--time-limit`` per condition and a wall-clock cap (the expansion's bound tightening is not covered by
the solver's time limit).  Results: ``bench/results/compositional.{json,md}``.

    python -m bench.bench_compositional --vehicles 2 3 5 10 100 --time-limit 300
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from trainer.separable import positivity_eps1, region, weights_from_decays
from verifier.model.certificate_io import certificate_to_json, load_certificate

ROOT = Path(__file__).resolve().parents[1]
CHECKPOINT = ROOT / "checkpoints" / "platoon_n100.json"


def family(vehicles: int) -> dict:
    """The checkpoint's (W, h, pi) and box for ``vehicles``, weights from its certified decays."""
    doc = json.loads(certificate_to_json(load_certificate(CHECKPOINT)))
    decays = {tuple(int(v) for v in key.split(",")): q
              for key, q in doc["metadata"]["separable"]["certified_decays"].items()}
    by_vehicle = {i: q for members, q in decays.items() for i in members}
    groups = {(i,): by_vehicle[min(i, max(by_vehicle))] for i in range(1, vehicles + 1)}
    doc["system"]["vehicles"] = vehicles
    doc["lyapunov"]["weights"] = [float(c) for c in weights_from_decays(vehicles, groups,
                                                                        doc["metadata"]["separable"]["margin"])]
    lo, hi = doc["region"]["lower"], doc["region"]["upper"]
    doc["region"] = region(vehicles, (lo[:4], hi[:4]))
    doc["eps1"] = positivity_eps1(doc)
    doc.pop("metadata")
    return doc


def run(path: Path, extra: list[str], wall_s: float) -> dict:
    started = time.perf_counter()
    try:
        done = subprocess.run([sys.executable, "-m", "verifier", "verify", "--json", "--quiet", str(path), *extra],
                              cwd=ROOT, capture_output=True, text=True, timeout=wall_s)
    except subprocess.TimeoutExpired:
        return {"wall_s": time.perf_counter() - started, "status": f"killed after {wall_s:g} s wall", "binaries": None}
    wall = time.perf_counter() - started
    report = json.loads(done.stdout.strip().splitlines()[-1])
    conds = report["conditions"]
    status = "/".join(conds[c]["status"] for c in ("positivity", "decrease"))
    return {"wall_s": wall, "status": status, "binaries": sum(c["binaries"] for c in conds.values()),
            "milps": sum(c["subproblems"] for c in conds.values())}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vehicles", type=int, nargs="+", default=[2, 3, 5, 10, 100])
    p.add_argument("--time-limit", type=float, default=300.0, help="monolithic: seconds per condition")
    p.add_argument("--repeats", type=int, default=3, help="compositional runs per N (median)")
    p.add_argument("--no-monolithic", action="store_true")
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "compositional")
    args = p.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.vehicles:
            path = Path(tmp) / f"n{n}.json"
            path.write_text(json.dumps(family(n)))
            comp = [run(path, [], 600.0) for _ in range(args.repeats)]
            row = {"vehicles": n, "compositional": {**comp[0], "wall_s": statistics.median(r["wall_s"] for r in comp),
                                                    "runs": [r["wall_s"] for r in comp]}}
            if not args.no_monolithic:
                row["monolithic"] = run(path, ["--strategy", "monolithic", "--time-limit", f"{args.time_limit:g}"],
                                        2 * args.time_limit + 120)
            rows.append(row)
            print(json.dumps(row), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps(rows, indent=1) + "\n")
    lines = ["| N | compositional (median wall s) | status | MILPs | binaries | monolithic (wall s) | status "
             "| binaries |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        c, m = r["compositional"], r.get("monolithic", {})
        lines.append(f"| {r['vehicles']} | {c['wall_s']:.1f} | {c['status']} | {c.get('milps', '-')} | {c['binaries']} "
                     f"| {m.get('wall_s', float('nan')):.1f} | {m.get('status', '-')} | {m.get('binaries', '-')} |")
    args.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    np.seterr(all="ignore")
    sys.exit(main())
