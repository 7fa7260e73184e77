"""Issue 34: every committed certificate's verify on two source trees, side by side in one run.

For each certificate and plan (``default``: the CLI's defaults, both conditions; ``positivity`` and
``decrease``: ``--condition X``), ``python -m verifier verify CERT --json --quiet [--condition X]`` runs in
each tree in turn (``cwd`` the tree: ``python -m`` puts it first on ``sys.path``), alternating the trees
``--repeats`` times.  Per run: wall seconds, the child's CPU seconds (user + system, all its threads; Python's
start-up, about 0.8 s here, included), the nodes and the reported solve seconds (wall, in the process) per
condition, and the verdicts.  Each row says whether the JSON reports are the same once the
run-dependent fields are removed (``RUN_DEPENDENT``), i.e. the same verdicts, bounds and ``proven``
statements.  Timings on the shared machine are noisy: compare
nodes, and CPU medians taken side by side; ``uptime`` is recorded before and after.

    git archive 0fbc1b7 | tar -x -C /tmp/main-0fbc1b7
    python bench/bench_trees.py --tree before=/tmp/main-0fbc1b7 --tree after=. --repeats 3
    python bench/bench_trees.py --tree before=/tmp/main-0fbc1b7 --tree after=. --cert checkpoints/platoon_n2.json
    python bench/bench_trees.py --tree after=. --plan-times     # each default condition against its own plan

Results: ``--out`` (default ``bench/results/milp34b_trees``) ``.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MONOLITHIC = ["platoon_n1", "platoon_n2", "platoon_n3", "platoon_n5", "perf_n1", "perf_n2", "perf_n3", "perf_n5",
              "learned_n1", "start_n1", "start_n2", "start_n3", "robust_n1", "robust_start_n1"]
PLANS = {"default": [], "positivity": ["--condition", "positivity"], "decrease": ["--condition", "decrease"]}
RUN_DEPENDENT = {"solve_time_s", "nodes", "subproblems", "message", "worst_point", "time_s", "binaries"}
"""Fields that depend on the run (times, the search's size, which side of a race won, the solver's worst
point) and not on the verdict: left out of the comparison, as is a verified condition's ``max_violation``
(the float64 value at that worst point)."""


def uptime() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def stripped(doc: object) -> object:
    """``doc`` without the run-dependent fields (recursively)."""
    if isinstance(doc, dict):
        drop = RUN_DEPENDENT | ({"max_violation"} if doc.get("status") == "verified" else set())
        return {k: stripped(v) for k, v in doc.items() if k not in drop}
    if isinstance(doc, list):
        return [stripped(v) for v in doc]
    return doc


def digest(report: object) -> str:
    """A digest of a ``stripped`` report (the JSON keeps one report per row and a digest per run)."""
    return hashlib.sha256(json.dumps(report, sort_keys=True).encode()).hexdigest()[:16]


def same_report(row: dict, labels: list[str]) -> bool:
    """Whether every run of the last two trees (or of the one tree) gave the same report once ``stripped``
    (an older tree's schema may differ: the first trees of three or more are there for their timings)."""
    digests = [r.get("report_digest") for label in labels[-2:] for r in row[label]["runs"]]
    return digests[0] is not None and all(d == digests[0] for d in digests)


def compact(row: dict, labels: list[str]) -> dict:
    """``row`` with the runs' reports replaced by their digests, the last tree's first report kept once."""
    first = row[labels[-1]]["runs"][0].get("report")
    for label in labels:
        for r in row[label]["runs"]:
            r.pop("report", None)
    row["report"] = first
    return row


def run(tree: Path, cert: Path, plan: str) -> dict:
    """One ``verify`` in ``tree``: wall and CPU seconds, nodes per condition, verdicts, the stripped report."""
    cmd = [sys.executable, "-m", "verifier", "verify", str(cert.resolve()), "--json", "--quiet", *PLANS[plan]]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    wall = time.perf_counter()
    out = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - wall
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    row: dict = {"wall_s": round(wall, 3), "cpu_s": round(cpu, 3), "exit": out.returncode}
    try:
        doc = json.loads(out.stdout)
    except json.JSONDecodeError:
        row["error"] = (out.stderr.strip().splitlines() or ["no output"])[-1]
        return row
    conds = doc.get("conditions", {})
    row["nodes"] = {c: r.get("nodes") for c, r in conds.items()}
    row["solve_s"] = {c: r.get("solve_time_s") for c, r in conds.items()}
    row["verdict"] = ",".join(f"{c}:{r.get('status')}" for c, r in conds.items())
    row["report"] = stripped(doc)
    row["report_digest"] = digest(row["report"])
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tree", action="append", help="LABEL=PATH of a source tree (one or more)")
    ap.add_argument("--cert", action="append", type=Path, help="certificates (default: the monolithic checkpoints)")
    ap.add_argument("--plans", nargs="+", default=list(PLANS), choices=list(PLANS))
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "milp34b_trees")
    ap.add_argument("--render", action="store_true", help="only rewrite --out's .md from its .json")
    ap.add_argument("--plan-times", action="store_true",
                    help="also print each condition's solve seconds in the default against its single plan")
    args = ap.parse_args()
    if args.render:
        render(args.out, args.plan_times)
        return
    if not args.tree:
        ap.error("give one or more --tree LABEL=PATH")
    trees = [(label, Path(path).resolve()) for label, path in (t.split("=", 1) for t in args.tree)]
    certs = args.cert or [ROOT / "checkpoints" / f"{n}.json" for n in MONOLITHIC]
    meta = {"uptime_before": uptime(), "trees": {label: str(p) for label, p in trees},
            "commits": {label: subprocess.run(["git", "-C", str(p), "rev-parse", "--short", "HEAD"],
                                              capture_output=True, text=True).stdout.strip() or "archive"
                        for label, p in trees}}
    print(f"# {meta['uptime_before']}; {meta['commits']}", flush=True)
    rows = []
    for cert in certs:
        for plan in args.plans:
            runs: dict[str, list[dict]] = {label: [] for label, _ in trees}
            for _ in range(args.repeats):
                for label, path in trees:
                    runs[label].append(run(path, cert, plan))
            row: dict = {"certificate": cert.stem, "plan": plan}
            for label, rs in runs.items():
                row[label] = {"runs": rs, "wall_s": statistics.median(r["wall_s"] for r in rs),
                              "cpu_s": statistics.median(r["cpu_s"] for r in rs),
                              "nodes": rs[0].get("nodes"), "verdict": rs[0].get("verdict", rs[0].get("error")),
                              "solve_s": {c: statistics.median(r["solve_s"][c] for r in rs if "solve_s" in r)
                                          for c in rs[0].get("solve_s", {})}}
            row["same_report"] = same_report(row, [label for label, _ in trees])
            rows.append(compact(row, [label for label, _ in trees]))
            cells = "  ".join(f"{label}: {row[label]['nodes']} {row[label]['cpu_s']:.2f} s CPU "
                              f"{row[label]['wall_s']:.2f} s wall" for label, _ in trees)
            print(f"{cert.stem:16s} {plan:10s} {row[trees[0][0]]['verdict']}  {cells}  same report: "
                  f"{row['same_report']}", flush=True)
    meta["uptime_after"] = uptime()
    meta["command"] = " ".join(sys.argv[1:])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    text = markdown(meta, rows, [label for label, _ in trees])
    if args.plan_times:
        text += "\n" + plan_times(rows, [label for label, _ in trees])
        text += "\n" + plan_totals(rows, [label for label, _ in trees])
    args.out.with_suffix(".md").write_text(text)
    print(text, flush=True)


def plan_times(rows: list[dict], labels: list[str]) -> str:
    """Per certificate and tree: each condition's solve seconds (median wall, in the process) in the default
    plan and under ``--condition``, and their ratio (the issue's rule: the default within 20%)."""
    by = {(r["certificate"], r["plan"]): r for r in rows}
    lines = ["| certificate | tree | condition | default solve s | single-condition solve s | ratio |",
             "|---|---|---|---|---|---|"]
    for (cert, plan), r in by.items():
        if plan != "default":
            continue
        for label in labels:
            for cond, t in r[label].get("solve_s", {}).items():
                single = by.get((cert, "positivity" if cond == "positivity" else "decrease"))
                s = None if single is None else single[label].get("solve_s", {}).get(cond)
                ratio = f"{t / s:.2f}" if s else "-"
                lines.append(f"| {cert} | {label} | {cond} | {t:.2f} | {'-' if s is None else f'{s:.2f}'} | {ratio} |")
    return "\n".join(lines) + "\n"


def plan_totals(rows: list[dict], labels: list[str]) -> str:
    """Per certificate and tree: the default's solve seconds over the conditions the single plans also prove,
    against ``--condition positivity`` plus ``--condition decrease`` (the issue's rule: within 20%).  A
    compositional proof reports one time for both conditions (their pair MILPs are shared): counted once."""
    by = {(r["certificate"], r["plan"]): r for r in rows}
    lines = ["| certificate | tree | default solve s | positivity alone + decrease alone | ratio | decrease nodes, "
             "default / alone |", "|---|---|---|---|---|---|"]
    for (cert, plan), r in by.items():
        single_rows = [by.get((cert, "positivity")), by.get((cert, "decrease"))]
        if plan != "default" or None in single_rows:
            continue
        for label in labels:
            single = {k: v for s in single_rows for k, v in s[label].get("solve_s", {}).items()}
            own = {k: v for k, v in r[label].get("solve_s", {}).items() if k in single}
            if not own:
                continue
            values = list(own.values())
            shared = len(values) > 1 and max(values) - min(values) <= 0.01 * max(values)
            total = max(values) if shared else sum(values)
            alone = sum(single[k] for k in own)
            nodes = (r[label]["nodes"] or {}).get("decrease"), (single_rows[1][label]["nodes"] or {}).get("decrease")
            lines.append(f"| {cert} | {label} | {total:.2f}{' (one proof)' if shared else ''} | {alone:.2f} | "
                         f"{total / alone:.2f} | {nodes[0]} / {nodes[1]} |")
    return "\n".join(lines) + "\n"


def markdown(meta: dict, rows: list[dict], labels: list[str]) -> str:
    """The table: per certificate and plan, each tree's nodes (per condition), CPU and wall medians."""
    lines = [f"`python bench/bench_trees.py {meta.get('command', '')}`; trees {meta['commits']}; before: "
             f"{meta['uptime_before']}; after: {meta['uptime_after']}", "",
             "| certificate | plan | verdict | " + " | ".join(f"{label} nodes | {label} CPU s | {label} wall s"
                                                           for label in labels) + " | same report |",
             "|---|---|---|" + "---|" * (3 * len(labels)) + "---|"]
    for r in rows:
        def nodes(cell: dict) -> str:
            return " / ".join(str(v) for v in (cell["nodes"] or {}).values())
        lines.append(f"| {r['certificate']} | {r['plan']} | {r[labels[-1]]['verdict']} | " + " | ".join(
            f"{nodes(r[label])} | {r[label]['cpu_s']:.2f} | {r[label]['wall_s']:.2f}" for label in labels)
            + f" | {same_report(r, labels)} |")
    return "\n".join(lines) + "\n"


def render(path: Path, with_plan_times: bool = False) -> None:
    """Rewrite ``path``'s ``.md`` from its ``.json`` (``--render``, with ``--plan-times`` the plan tables too)."""
    doc = json.loads(path.with_suffix(".json").read_text())
    labels = list(doc["meta"]["trees"])
    text = markdown(doc["meta"], doc["rows"], labels)
    if with_plan_times:
        text += "\n" + plan_times(doc["rows"], labels) + "\n" + plan_totals(doc["rows"], labels)
    path.with_suffix(".md").write_text(text)


if __name__ == "__main__":
    main()
