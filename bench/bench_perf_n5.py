"""perf_n5's decrease (issue 24): the proof's wall time per source tree, the paper's formulation, and the
sub-problems of each plan, on this machine, with the load average beside every figure.

    python bench/bench_perf_n5.py --tree before=/tmp/main-7634b06 --tree after=. --repeats 3 --paper
    python bench/bench_perf_n5.py --sub-problems --limit 60          # this tree's slabs and clamp pieces

``--tree LABEL=PATH`` runs ``python -m verifier verify checkpoints/perf_n5.json --json --quiet`` with
``PYTHONPATH=PATH`` (the CLI's defaults: 2 workers on this machine, prove mode), alternating the trees
``--repeats`` times.  ``--paper`` adds the paper's formulation on the first tree (IBP bounds, one binary
per unstable neuron, the whole box, no cutoff, one worker) under ``--paper-limit-s``.  ``--sub-problems``
solves, in this process and this tree, each slab of the slab plan (hole ``s * region``) and each piece of
the clamp plan (``verifier.encoding.splitting.clamp_plan``) with one thread and ``--limit`` seconds each.
Results: ``bench/results/perf_n5.json`` and a markdown table ``bench/results/perf_n5.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CERT = ROOT / "checkpoints" / "perf_n5.json"
PAPER = ["--bounds", "ibp", "--split", "none", "--no-cutoff", "--workers", "1", "--no-reductions",
         "--condition", "decrease"]


def load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def run_tree(label: str, path: str, extra: list[str], limit_s: float | None) -> dict:
    """One CLI run of perf_n5 with ``PYTHONPATH=path``: wall time and the report's decrease."""
    cmd = [sys.executable, "-m", "verifier", "verify", str(CERT), "--json", "--quiet", *extra]
    # run in the tree itself: ``python -m`` puts the working directory first on sys.path
    if limit_s is not None:
        cmd += ["--time-limit-s", f"{limit_s:g}"]
    env = dict(os.environ, PYTHONPATH=str(Path(path).resolve()))
    before = load()
    t = time.perf_counter()
    out = subprocess.run(cmd, cwd=Path(path).resolve(), env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t
    row = {"tree": label, "args": " ".join(extra), "wall_s": round(wall, 2), "exit": out.returncode,
           "load_before": before, "load_after": load()}
    try:
        report = json.loads(out.stdout)
    except json.JSONDecodeError:
        row["error"] = out.stderr.strip()[-300:]
        return row
    dec = report["conditions"]["decrease"]
    row.update(status=dec["status"], decrease_s=round(dec["solve_time_s"], 2), nodes=dec["nodes"],
               subproblems=dec["subproblems"], upper_bound=dec["upper_bound"],
               proven=None if dec["proven"] is None else dec["proven"]["statement"],
               plan=dec["message"].split("; ")[1].split(":")[0] if "; " in dec["message"] else dec["message"])
    return row


def sub_problems(limit: float) -> list[dict]:
    """This tree's slabs (the slab plan around the hole) and clamp pieces, one thread each."""
    import numpy as np

    from verifier.compiled.problem import Problem
    from verifier.compiled.scaling import normalised
    from verifier.encoding.splitting import clamp_plan, homogeneous_scale, slab_boxes
    from verifier.model.certificate_io import load_certificate
    from verifier.options import VerifyOptions
    from verifier.solvers.subproblem import BoxTask, solve_box

    _, problem = normalised(Problem.from_certificate(load_certificate(CERT)))
    s = homogeneous_scale(problem, "lp")
    options = VerifyOptions.of(workers=1, threads=1)
    plans = {"slabs": [BoxTask(lo, hi) for lo, hi in slab_boxes(problem.lower, problem.upper, s)]}
    clamp = clamp_plan(problem, s)
    if clamp is not None and clamp.zeta is not None:
        plans["clamp"] = [BoxTask(lo, hi, zeta=z) for (lo, hi), z in zip(clamp.boxes, clamp.zeta, strict=True)]
    rows = []
    for name, tasks in plans.items():
        for i, task in enumerate(tasks):
            before = load()
            t = time.perf_counter()
            out = solve_box(problem, "decrease", task, options, 1e-6, limit)
            rows.append({"plan": name, "piece": i, "proven": out.proven, "upper_bound": out.upper_bound,
                         "nodes": out.nodes, "binaries": out.binaries,
                         "time_s": round(time.perf_counter() - t, 2), "load_before": before,
                         "fixed": [int(k) for k in np.flatnonzero(task.lower == task.upper)]})
            print(json.dumps(rows[-1]), flush=True)
    return rows


def markdown(runs: list[dict], pieces: list[dict]) -> str:
    lines = []
    if runs:
        lines += ["| tree | args | status | wall s | decrease s | nodes | sub-problems | plan | load before |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for r in runs:
            lines.append(f"| {r['tree']} | {r['args'] or 'defaults'} | {r.get('status', r.get('error'))} | "
                         f"{r['wall_s']} | {r.get('decrease_s')} | {r.get('nodes')} | {r.get('subproblems')} | "
                         f"{r.get('plan')} | {r['load_before']} |")
        lines += ["", "Proven statements:"] + sorted({f"* {r['tree']}: {r.get('proven')}" for r in runs}) + [""]
    if pieces:
        for name in sorted({p["plan"] for p in pieces}):
            rows = [p for p in pieces if p["plan"] == name]
            done = sum(p["proven"] for p in rows)
            lines.append(f"* {name}: {len(rows)} sub-problems, {done} proven, "
                         f"{sum(p['time_s'] for p in rows):.1f} s, {sum(p['nodes'] for p in rows)} nodes, "
                         f"binaries {min(p['binaries'] for p in rows)}-{max(p['binaries'] for p in rows)}")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tree", action="append", default=[], help="LABEL=PATH of a source tree")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--limit-s", type=float, default=None, help="--time-limit-s of each CLI run")
    parser.add_argument("--paper", action="store_true", help="add the paper's formulation on the first tree")
    parser.add_argument("--paper-limit-s", type=float, default=600.0)
    parser.add_argument("--sub-problems", action="store_true")
    parser.add_argument("--limit", type=float, default=60.0, help="seconds per sub-problem")
    parser.add_argument("--out", default=str(ROOT / "bench" / "results" / "perf_n5"))
    args = parser.parse_args(argv)
    trees = [t.split("=", 1) for t in args.tree]
    runs: list[dict] = []
    for _ in range(args.repeats):
        for label, path in trees:
            runs.append(run_tree(label, path, [], args.limit_s))
            print(json.dumps(runs[-1]), flush=True)
    if args.paper and trees:
        runs.append(run_tree(trees[0][0], trees[0][1], PAPER, args.paper_limit_s))
        print(json.dumps(runs[-1]), flush=True)
    pieces = sub_problems(args.limit) if args.sub_problems else []
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps({"runs": runs, "sub_problems": pieces}, indent=1))
    out.with_suffix(".md").write_text(markdown(runs, pieces))
    print(markdown(runs, pieces))


if __name__ == "__main__":
    main()
