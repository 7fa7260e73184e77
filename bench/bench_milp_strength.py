"""Issue 34: what each formulation step buys, per certificate and plan, by node counts (load-independent).

For each certificate and plan (``default``: both conditions, the CLI's defaults; ``positivity`` and
``decrease``: ``--condition X``), the same ``verify_certificate`` run in this process with the steps
added one by one, side by side: ``base`` (neither step: the formulation before issue 34), ``facets``
(the controllers' graph-hull rows, ``verifier.encoding.region_hull``: today's default) and ``tightened`` (facets
and the bound tightening under the cutoff, ``verifier.encoding.cutoff_bounds``, off by default).  The facets are
switched off by replacing their entry point with a no-op in this process, the tightening switched on
through ``HighsSolver``'s default.  Printed per row: nodes, binaries, wall and CPU
seconds (this process, all threads), the verdict and whether the ``proven`` statement is the same.

    python bench/bench_milp_strength.py                                 # the small checkpoints
    python bench/bench_milp_strength.py --cert checkpoints/platoon_n5.json --cert checkpoints/perf_n5.json
    python bench/bench_milp_strength.py --plans decrease --repeats 3    # medians of 3

Results: ``bench/results/milp_strength.json`` and a markdown table ``bench/results/milp_strength.md``;
``uptime``'s load averages are recorded beside them (timings on a shared machine are noisy: compare the
node counts, and the ratios measured side by side in one run).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import verifier.encoding.conditions as conditions  # noqa: E402
import verifier.strategies.level_set as level_set  # noqa: E402
from verifier.model.certificate_io import load_certificate  # noqa: E402
from verifier.options import VerifyOptions  # noqa: E402
from verifier.solvers.highs_backend import HighsSolver  # noqa: E402
from verifier.verify import verify_certificate  # noqa: E402

SMALL = ["platoon_n1", "platoon_n2", "platoon_n3", "perf_n1", "perf_n2", "perf_n3"]
PLANS = {"default": ("positivity", "decrease"), "positivity": ("positivity",), "decrease": ("decrease",)}


STEPS = ("base", "facets", "tightened")


@contextmanager
def step(name: str) -> Iterator[None]:
    """``base``: neither step; ``facets``: the graph-hull rows (the default); ``tightened``: both."""
    saved = (HighsSolver.__init__.__defaults__, conditions.add_graph_facets, level_set.add_graph_facets)
    if name == "tightened":  # every HighsSolver() of this process with cutoff_tightening=True
        HighsSolver.__init__.__defaults__ = (False, True)
    if name == "base":
        conditions.add_graph_facets = level_set.add_graph_facets = lambda *args, **kwargs: 0
    try:
        yield
    finally:
        HighsSolver.__init__.__defaults__, conditions.add_graph_facets, level_set.add_graph_facets = saved


def run(cert_path: Path, plan: str, name: str) -> dict:
    cert = load_certificate(cert_path)
    options = VerifyOptions.of(conditions=PLANS[plan], mode="prove")
    with step(name):
        wall, cpu = time.perf_counter(), time.process_time()
        report = verify_certificate(cert, options)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    conds = report.conditions
    return {
        "nodes": sum(r.nodes or 0 for r in conds.values()),
        "binaries": sum(r.binaries or 0 for r in conds.values()),
        "wall_s": round(wall, 3), "cpu_s": round(cpu, 3),
        "verdict": ",".join(f"{c}:{r.status.value}" for c, r in conds.items()),
        "proven": {c: (r.proven.statement if r.proven else None) for c, r in conds.items()},
        "per_condition_nodes": {c: r.nodes for c, r in conds.items()},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cert", action="append", type=Path, help="certificates (default: the small checkpoints)")
    ap.add_argument("--plans", nargs="+", default=list(PLANS), choices=list(PLANS))
    ap.add_argument("--steps", nargs="+", default=list(STEPS), choices=list(STEPS))
    ap.add_argument("--repeats", type=int, default=1, help="runs per cell; the wall and CPU are medians")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "milp_strength")
    args = ap.parse_args()
    certs = args.cert or [ROOT / "checkpoints" / f"{n}.json" for n in SMALL]
    uptime = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    print(f"# {uptime}; commit {commit}; {os.cpu_count()} CPUs", flush=True)
    rows = []
    for cert in certs:
        for plan in args.plans:
            row: dict = {"certificate": cert.stem, "plan": plan}
            for name in args.steps:
                runs = [run(cert, plan, name) for _ in range(args.repeats)]
                cell = runs[0] | {"wall_s": statistics.median(r["wall_s"] for r in runs),
                                  "cpu_s": statistics.median(r["cpu_s"] for r in runs)}
                row[name] = cell
            names = [n for n in args.steps if n in row]
            row["same_proven"] = all(row[n]["proven"] == row[names[0]]["proven"] for n in names)
            row["same_verdict"] = all(row[n]["verdict"] == row[names[0]]["verdict"] for n in names)
            rows.append(row)
            cells = "  ".join(f"{n}: {row[n]['nodes']} nodes {row[n]['wall_s']:.2f} s wall {row[n]['cpu_s']:.2f} s CPU"
                              for n in names)
            print(f"{cert.stem:12s} {plan:10s} {row[names[0]]['verdict']:40s} {cells}  same proven: "
                  f"{row['same_proven']}", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = {"uptime_before": uptime, "uptime_after": subprocess.run(["uptime"], capture_output=True,
                                                                    text=True).stdout.strip(), "commit": commit}
    args.out.with_suffix(".json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    lines = [f"`python bench/bench_milp_strength.py` at {commit}; {meta['uptime_before']}", "",
             "| certificate | plan | verdict | " + " | ".join(f"{n} nodes | {n} wall s | {n} CPU s" for n in args.steps)
             + " | same proven |", "|---|---|---|" + "---|" * (3 * len(args.steps)) + "---|"]
    for r in rows:
        names = [n for n in args.steps if n in r]
        lines.append(f"| {r['certificate']} | {r['plan']} | {r[names[0]]['verdict']} | " + " | ".join(
            f"{r[n]['nodes']} | {r[n]['wall_s']:.2f} | {r[n]['cpu_s']:.2f}" for n in names)
            + f" | {r['same_proven']} |")
    args.out.with_suffix(".md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
