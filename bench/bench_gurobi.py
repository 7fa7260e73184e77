"""Issue 34: the project's decrease proof against Gurobi on the paper's formulation, side by side in one run.

Paper's formulation: IBP bounds, one binary per unstable neuron (no reductions), the whole box, plain
maximisation (no cutoff), the model the project builds with ``build_condition(..., method="ibp",
reductions=False)`` in the same normalised units (``verifier.compiled.scaling.normalised``), handed to Gurobi
as it is (``gurobipy``, the ``bench`` extra; its pip licence is size-limited, enough at N = 3) with
``--threads`` threads (default 2), ``MIPGap = 0``, ``MIPGapAbs = --gap-abs`` (default 1e-6, the project's
tolerance in the same units: the plain maximisation then ends when it has proven ``max <= incumbent +
1e-6``, the proof the project gives; 1e-9, HiGHS's ``mip_abs_gap``, asks far more of it) and the
feasibility tolerances of the project's HiGHS (1e-9).  Project: ``verify_certificate(cert,
conditions=("decrease",), mode="prove")`` with the CLI's defaults, in this process (``--project-plan default``: the
default verify, positivity then the decrease, timed whole).  The two alternate
``--repeats`` times; printed: each run's wall time, nodes and answer, then the medians and their ratio,
with ``uptime`` before and after.

    pip install -e '.[bench]'
    python bench/bench_gurobi.py --cert checkpoints/platoon_n3.json --repeats 3 --gurobi-limit-s 600
    python bench/bench_gurobi.py --project-plan default --repeats 1 --project-repeats 5 \
        --out bench/results/gurobi_default.json

Results: ``bench/results/gurobi.json``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from verifier.compiled.problem import Problem  # noqa: E402
from verifier.compiled.scaling import normalised  # noqa: E402
from verifier.encoding.conditions import build_condition  # noqa: E402
from verifier.encoding.milp import Milp  # noqa: E402
from verifier.model.certificate_io import load_certificate  # noqa: E402
from verifier.options import VerifyOptions  # noqa: E402
from verifier.solvers.highs_backend import MIP_FEASIBILITY_TOL, PRIMAL_FEASIBILITY_TOL  # noqa: E402
from verifier.verify import verify_certificate  # noqa: E402


def uptime() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def gurobi_solve(milp: Milp, threads: int, limit_s: float, gap_abs: float) -> dict:
    """Maximise ``milp`` with Gurobi: the rows ``row_lower <= A v <= row_upper`` as given (one-sided rows once,
    ranged rows twice), binaries as binaries."""
    import gurobipy as gp  # the bench extra; imported here so that the module loads without it

    env = gp.Env(empty=True)
    env.setParam("OutputFlag", 0)
    env.start()
    m = gp.Model(env=env)
    vtype = np.where(milp.integrality, "B", "C")
    v = m.addMVar(milp.num_cols, lb=milp.col_lower, ub=milp.col_upper, vtype=vtype)
    A = milp.A.tocsr()
    lo_rows = np.flatnonzero(np.isfinite(milp.row_lower))
    hi_rows = np.flatnonzero(np.isfinite(milp.row_upper))
    if lo_rows.size:
        m.addMConstr(A[lo_rows], v, ">", milp.row_lower[lo_rows])
    if hi_rows.size:
        m.addMConstr(A[hi_rows], v, "<", milp.row_upper[hi_rows])
    m.setMObjective(None, milp.c, milp.offset, sense=gp.GRB.MAXIMIZE)
    for name, value in (("Threads", threads), ("MIPGap", 0.0), ("MIPGapAbs", gap_abs),
                        ("FeasibilityTol", PRIMAL_FEASIBILITY_TOL), ("IntFeasTol", MIP_FEASIBILITY_TOL),
                        ("TimeLimit", limit_s)):
        m.setParam(name, value)
    t = time.perf_counter()
    m.optimize()
    wall = time.perf_counter() - t
    status = {gp.GRB.OPTIMAL: "optimal", gp.GRB.TIME_LIMIT: "time_limit"}.get(m.Status, f"status {m.Status}")
    out = {"status": status, "wall_s": round(wall, 3), "nodes": int(m.NodeCount), "binaries": milp.num_binaries,
           "objective": m.ObjVal if m.SolCount else None, "bound": m.ObjBound, "version": ".".join(
               str(x) for x in gp.gurobi.version())}
    m.dispose()
    env.dispose()
    return out


def project_solve(cert_path: Path, plan: str) -> dict:
    """The project's proof: ``plan`` "decrease" is ``verify --condition decrease`` (the whole-box plan),
    "default" the default ``verify`` (positivity, then the decrease by the plan it picks: the level-set plan
    on platoon_n3); the wall covers the whole verify, ``decrease_s`` the decrease's own solve."""
    cert = load_certificate(cert_path)
    conditions = ("decrease",) if plan == "decrease" else ("positivity", "decrease")
    t = time.perf_counter()
    res = verify_certificate(cert, VerifyOptions.of(conditions=conditions, mode="prove")).conditions["decrease"]
    return {"status": res.status.value, "wall_s": round(time.perf_counter() - t, 3), "nodes": res.nodes,
            "binaries": res.binaries, "decrease_s": round(res.solve_time_s, 3), "plan": plan}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cert", type=Path, default=ROOT / "checkpoints" / "platoon_n3.json")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--project-repeats", type=int, default=1, help="project runs before each Gurobi run")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--gurobi-limit-s", type=float, default=600.0)
    ap.add_argument("--gap-abs", type=float, default=1e-6, help="Gurobi's MIPGapAbs (normalised units)")
    ap.add_argument("--project-plan", choices=("decrease", "default"), default="decrease",
                    help="the project's run: --condition decrease (default) or the default verify (both conditions)")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "gurobi.json")
    args = ap.parse_args()
    _, problem = normalised(Problem.from_certificate(load_certificate(args.cert)))
    paper = build_condition(problem, "decrease", method="ibp", reductions=False).milp
    before = uptime()
    print(f"# {before}", flush=True)
    runs: dict[str, list[dict]] = {"project": [], "gurobi": []}
    for k in range(args.repeats):
        for _ in range(args.project_repeats):
            runs["project"].append(project_solve(args.cert, args.project_plan))
            print(f"run {k} project {runs['project'][-1]}", flush=True)
        runs["gurobi"].append(gurobi_solve(paper, args.threads, args.gurobi_limit_s, args.gap_abs))
        print(f"run {k} gurobi  {runs['gurobi'][-1]}", flush=True)
    med = {k: statistics.median(r["wall_s"] for r in v) for k, v in runs.items()}
    after = uptime()
    summary = {"certificate": args.cert.stem, "gap_abs": args.gap_abs, "threads": args.threads,
               "project_plan": args.project_plan,
               "median_wall_s": med, "ratio": round(med["gurobi"] / med["project"], 2),
               "uptime_before": before, "uptime_after": after, "runs": runs,
               "commit": subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                                        capture_output=True, text=True).stdout.strip()}
    open_runs = sum(r["status"] != "optimal" for r in runs["gurobi"])
    summary["gurobi_unproven_runs"] = open_runs
    at_least = ">= " if open_runs else ""  # a run that hit its limit proved nothing: its time is a lower bound
    print(f"# {after}\nmedians: project {med['project']:.2f} s, Gurobi {med['gurobi']:.2f} s"
          f"{f' ({open_runs} run(s) at the time limit, no proof)' if open_runs else ''}: ratio "
          f"{at_least}{summary['ratio']}x", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
