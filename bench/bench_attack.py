"""Worst mode on certificates with a known worst violation: time to the first counterexample and the final
worst value against the known optimum (issue 15).

Cases: the two Gurobi-proven reference certificates (``tests/verifier/data/worst-mode-*.json``, copies of
``../shared/cases``) and the closed-form violated platoon cases ``platoon-N{n}-fails`` of the benchmark
suite (their worst decrease violation is not known in closed form; a "worst case (proven)" run gives it).
Each case runs ``verify --mode worst --condition decrease`` with the given time limit.  The time to the
first counterexample is when the progress callback first reports a violation > 0, the time to within 1%
when it first reports >= 99% of the known worst (the MILP incumbent, or the attack's float64 point; a
MILP incumbent may still fail the float64 re-check, the final status says what survived).  Then the
same in prove mode: its verdict and wall time.  Results go to ``bench/results/attack_LABEL.json`` and a
markdown table ``bench/results/attack_LABEL.md``.

    PYTHONPATH=. python bench/bench_attack.py --time-limit 120 --label after
    PYTHONPATH=/path/to/old/tree python bench/bench_attack.py --time-limit 120 --label before

(``PYTHONPATH`` picks the tree whose ``verifier`` is measured; without it the installed one is used.)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from importlib.metadata import version
from pathlib import Path

from verifier.model.certificate import Certificate
from verifier.model.certificate_io import load_certificate
from verifier.model.known_cases import platoon_case
from verifier.options import VerifyOptions
from verifier.results import Progress
from verifier.verify import verify_certificate

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "verifier" / "data"
# Gurobi-proven worst decrease violations (../shared/cases/README.md)
KNOWN_WORST = {"worst-mode-r17": 0.51305, "worst-mode-t05": 1.22381}


def cases(closed_form: list[int]) -> list[tuple[str, Certificate, float | None]]:
    out: list[tuple[str, Certificate, float | None]] = [
        (name, load_certificate(DATA / f"{name}.json"), worst) for name, worst in KNOWN_WORST.items()
    ]
    for n in closed_form:
        c = platoon_case(n, holds=False)
        out.append((c.name, c.certificate, None))
    return out


def run(name: str, cert: Certificate, known: float | None, time_limit: float) -> dict:
    first: list[float] = []
    near: list[float] = []  # time to within 1% of the known worst
    start = time.perf_counter()

    def progress(p: Progress) -> None:
        if not first and p.best_violation is not None and p.best_violation > 0.0:
            first.append(time.perf_counter() - start)
        if known is not None and not near and p.best_violation is not None and p.best_violation >= 0.99 * known:
            near.append(time.perf_counter() - start)

    report = verify_certificate(
        cert, VerifyOptions.of(conditions=("decrease",), mode="worst", time_limit_s=time_limit, progress=progress)
    )
    res = report.conditions["decrease"]
    wall = time.perf_counter() - start
    if res.max_violation is not None and res.max_violation > 0.0 and not first:
        first.append(wall)  # found without a progress report (a fast solve)
    t0 = time.perf_counter()
    prove = verify_certificate(cert, VerifyOptions.of(conditions=("decrease",), mode="prove", time_limit_s=time_limit))
    prove_s = time.perf_counter() - t0
    row = dict(case=name, status=res.status.value, worst=res.max_violation, known=known,
               first_cex_s=first[0] if first else None, within_1pct_s=near[0] if near else None, time_s=wall,
               message=res.message,
               prove_status=prove.conditions["decrease"].status.value, prove_s=prove_s)
    if known is not None and res.max_violation is not None:
        row["gap_pct"] = 100.0 * (known - res.max_violation) / known
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--time-limit", type=float, default=120.0)
    p.add_argument("--closed-form", type=int, nargs="*", default=[1, 2, 3, 4, 5, 6], metavar="N")
    p.add_argument("--label", default="after", help="a name for this run (before/after)")
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "results")
    args = p.parse_args()
    rows = []
    for name, cert, known in cases(args.closed_form):
        row = run(name, cert, known, args.time_limit)
        print(json.dumps(row), flush=True)
        rows.append(row)
    args.out.mkdir(parents=True, exist_ok=True)
    meta = dict(label=args.label, time_limit_s=args.time_limit, python=platform.python_version(),
                highspy=version("highspy"), cores=os.cpu_count())
    path = args.out / f"attack_{args.label}.json"
    path.write_text(json.dumps(dict(meta=meta, rows=rows), indent=1) + "\n")
    lines = [f"label {args.label}, time limit {args.time_limit:g} s, decrease", "",
             "| case | worst: status | worst | known | gap % | first cex s | within 1% s | time s "
             "| prove: status, time s |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        gap = "-" if r.get("gap_pct") is None else f"{r['gap_pct']:.2f}"
        worst = "-" if r["worst"] is None else f"{r['worst']:.5g}"
        known = "-" if r["known"] is None else f"{r['known']:.5g}"
        first = "-" if r["first_cex_s"] is None else f"{r['first_cex_s']:.2f}"
        near = "-" if r["within_1pct_s"] is None else f"{r['within_1pct_s']:.2f}"
        lines.append(f"| {r['case']} | {r['status']} | {worst} | {known} | {gap} | {first} | {near} "
                     f"| {r['time_s']:.1f} | {r['prove_status']}, {r['prove_s']:.2f} |")
    (args.out / f"attack_{args.label}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
