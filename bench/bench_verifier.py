"""Verifier benchmark: the naive formulation against the improved one, side by side, same time limit.

naive    = IBP bounds, one binary per unstable neuron, whole box, plain maximisation (no cutoff), one
           thread (the paper's formulation);
improved = symbolic + LP-tightened bounds, binary-free convex last layer of V where exact, face/slab
           reduction where homogeneity allows, HiGHS cutoff, sub-problems in parallel (one thread per core).

Suite: the closed-form platoon cases for N = 1..6 (verified and violated), the same functions widened to
8/16-neuron controllers for N = 1..3, and every certificate under checkpoints/.  Results go to
``bench/results/verifier.json`` and a markdown table ``bench/results/verifier.md``.

    python bench/bench_verifier.py --time-limit 300                 # the side-by-side suite
    python bench/bench_verifier.py --ablation CERT.json             # each change on top of the last
    python bench/bench_verifier.py --no-suite --scale-to 10         # improved only, N = 7..10
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import highspy

from verifier.model.certificate import Certificate
from verifier.model.certificate_io import load_certificate
from verifier.model.known_cases import platoon_case
from verifier.options import VerifyOptions
from verifier.verify import verify_certificate

ROOT = Path(__file__).resolve().parents[1]

CONFIGS = {
    "naive": dict(bounds="ibp", split="none", cutoff=False, workers=1, reductions=False),
    "improved": dict(bounds="lp", split="auto", cutoff=True, workers=0),
}


def suite(include_checkpoints: bool) -> list[tuple[str, Certificate]]:
    cases = []
    for n in range(1, 7):
        for holds in (True, False):
            c = platoon_case(n, holds)
            cases.append((c.name, c.certificate))
    for n in (1, 2, 3):
        for copies in (4, 8):
            for holds in (True, False):
                c = platoon_case(n, holds, c_copies=copies)
                cases.append((c.name, c.certificate))
    if include_checkpoints:
        for p in sorted((ROOT / "checkpoints").rglob("*.json")):
            cases.append((f"checkpoint:{p.relative_to(ROOT / 'checkpoints')}", load_certificate(p)))
    return cases


def run_case(name: str, cert: Certificate, time_limit: float) -> list[dict]:
    rows = []
    for condition in ("positivity", "decrease"):
        row = {"case": name, "condition": condition, "state_dim": cert.state_dim}
        for config, opts in CONFIGS.items():
            t0 = time.perf_counter()
            res = verify_certificate(
                cert, VerifyOptions.of(conditions=(condition,), mode="prove", time_limit_s=time_limit, **opts)
            ).conditions[condition]
            row[config] = {
                "status": res.status.value, "binaries": res.binaries, "nodes": res.nodes,
                "subproblems": res.subproblems, "time_s": round(time.perf_counter() - t0, 3),
                "max_violation": res.max_violation, "upper_bound": res.upper_bound,
            }
        row["ratio"] = round(row["naive"]["time_s"] / max(row["improved"]["time_s"], 1e-9), 2)
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def scale_up(max_n: int, time_limit: float) -> list[dict]:
    """The improved verifier alone on the verified closed-form cases for N = 7 .. max_n (how far it goes)."""
    rows = []
    for n in range(7, max_n + 1):
        case = platoon_case(n, True)
        t0 = time.perf_counter()
        report = verify_certificate(case.certificate, VerifyOptions.of(time_limit_s=time_limit, **CONFIGS["improved"]))
        row = {"case": case.name, "state_dim": 2 * n, "verified": report.verified,
               "time_s": round(time.perf_counter() - t0, 2),
               "conditions": {k: {"status": v.status.value, "binaries": v.binaries, "nodes": v.nodes,
                                  "time_s": round(v.solve_time_s, 2)} for k, v in report.conditions.items()}}
        rows.append(row)
        print(json.dumps(row), flush=True)
        if not report.verified:
            break
    return rows


ABLATION = [
    ("naive (paper)", dict(bounds="ibp", split="none", cutoff=False, workers=1, reductions=False)),
    ("+ LP-tightened bounds", dict(bounds="lp", split="none", cutoff=False, workers=1, reductions=False)),
    ("+ cutoff", dict(bounds="lp", split="none", cutoff=True, workers=1, reductions=False)),
    ("+ faces, 1 thread", dict(bounds="lp", split="faces", cutoff=True, workers=1, reductions=False)),
    ("+ faces, 2 threads", dict(bounds="lp", split="faces", cutoff=True, workers=2, reductions=False)),
    ("+ binary reductions (faces, 2 threads)", dict(bounds="lp", split="faces", cutoff=True, workers=2)),
    ("+ binary reductions (whole box, 1 thread)", dict(bounds="lp", split="none", cutoff=True, workers=1)),
    ("race whole box vs faces (default)", dict(bounds="lp", split="auto", cutoff=True, workers=2)),
]


def ablation(cases: list[tuple[str, Certificate]], time_limit: float) -> list[dict]:
    """Each change on top of the previous one, decrease condition, prove mode."""
    rows = []
    for name, cert in cases:
        for label, opts in ABLATION:
            res = verify_certificate(
                cert, VerifyOptions.of(conditions=("decrease",), time_limit_s=time_limit, **opts)
            ).conditions["decrease"]
            row = {"case": name, "config": label, "status": res.status.value, "binaries": res.binaries,
                   "nodes": res.nodes, "time_s": round(res.solve_time_s, 2)}
            rows.append(row)
            print(json.dumps(row), flush=True)
    return rows


def markdown(rows: list[dict], time_limit: float) -> str:
    lines = [
        f"time limit {time_limit:g} s per condition and configuration; ratio = naive time / improved time "
        "(a time-limited naive run makes the ratio a lower bound, marked >=)",
        "",
        "| case | cond | naive: verdict, binaries, nodes, time s | improved: verdict, binaries (subproblems), "
        "nodes, time s | ratio |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        a, b = r["naive"], r["improved"]
        ratio = (">=" if a["status"] == "unknown" else "") + f"{r['ratio']:g}"
        lines.append(
            f"| {r['case']} | {r['condition'][:3]} | {a['status']}, {a['binaries']}, {a['nodes']}, {a['time_s']:.2f} "
            f"| {b['status']}, {b['binaries']} ({b['subproblems']}), {b['nodes']}, {b['time_s']:.2f} | {ratio} |"
        )
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--time-limit", type=float, default=120.0)
    ap.add_argument("--only", default="", help="run only cases whose name contains this")
    ap.add_argument("--no-checkpoints", action="store_true")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results"))
    ap.add_argument("--scale-to", type=int, default=0, metavar="N",
                    help="then run the improved verifier alone on the closed-form cases N = 7..N")
    ap.add_argument("--no-suite", action="store_true", help="skip the side-by-side suite")
    ap.add_argument("--ablation", nargs="*", metavar="CERT",
                    help="instead: each change on top of the previous one, on the N=3 closed-form case and "
                         "these certificates")
    args = ap.parse_args()
    if args.ablation is not None:
        cases = [("platoon-N3-holds", platoon_case(3, True).certificate)]
        cases += [(Path(p).name, load_certificate(p)) for p in args.ablation]
        rows = ablation(cases, args.time_limit)
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        lines = [f"command: `python {' '.join(sys.argv)}`", "",
                 "| case | configuration | verdict | binaries | nodes | time s | vs previous | vs naive |",
                 "|---|---|---|---|---|---|---|---|"]
        for i, r in enumerate(rows):
            first = next(x for x in rows if x["case"] == r["case"])
            prev = rows[i - 1] if i and rows[i - 1]["case"] == r["case"] else r
            lines.append(f"| {r['case']} | {r['config']} | {r['status']} | {r['binaries']} | {r['nodes']} | "
                         f"{r['time_s']} | {prev['time_s'] / max(r['time_s'], 1e-9):.2f}x | "
                         f"{first['time_s'] / max(r['time_s'], 1e-9):.2f}x |")
        (out / "verifier_ablation.md").write_text("\n".join(lines) + "\n")
        (out / "verifier_ablation.json").write_text(json.dumps(rows, indent=1))
        return 0
    rows = []
    for name, cert in ([] if args.no_suite else suite(not args.no_checkpoints)):
        if args.only in name:
            rows.extend(run_case(name, cert, args.time_limit))
    scale = scale_up(args.scale_to, args.time_limit) if args.scale_to else []
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"python": sys.version.split()[0], "highs": highspy.Highs().version(), "machine": platform.machine(),
            "command": " ".join(["python", *sys.argv]), "time_limit_s": args.time_limit}
    stem = "verifier_scale" if args.no_suite else "verifier"
    (out / f"{stem}.json").write_text(json.dumps({"meta": meta, "rows": rows, "scale": scale}, indent=1))
    text = f"command: `{meta['command']}`\n\n" + (markdown(rows, args.time_limit) if rows else "")
    if scale:
        text += "\n| case | state dim | verified | positivity s | decrease s (binaries, nodes) | total s |\n"
        text += "|---|---|---|---|---|---|\n"
        for r in scale:
            p, d = r["conditions"]["positivity"], r["conditions"]["decrease"]
            text += (f"| {r['case']} | {r['state_dim']} | {r['verified']} | {p['time_s']} | {d['time_s']} "
                     f"({d['binaries']}, {d['nodes']}) | {r['time_s']} |\n")
    (out / f"{stem}.md").write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
