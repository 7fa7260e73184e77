"""Issue 19's audit family: separable certificates at +-0.5% and +-3% of their closed-form limits.

Every verdict is compared with the truth (``tests/verifier/separable_limits.py``); a ``verified`` false
claim is a soundness failure, a ``violated`` true claim too, and every counterexample is re-evaluated
from G and M alone.  Run: ``PYTHONPATH=. python bench/bench_separable_limits.py [--vehicles 1 2 6 100]
[--strategy compositional|monolithic] [--out bench/results/separable_limits.md]``.
"""

from __future__ import annotations

import argparse
import collections
import time
from pathlib import Path

import numpy as np

from tests.verifier.separable_limits import family, violation
from verifier.model.certificate import Certificate
from verifier.options import VerifyOptions
from verifier.verify import verify_certificate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, nargs="+", default=[1, 2, 6, 100])
    ap.add_argument("--strategy", default="auto")
    ap.add_argument("--time-limit", type=float, default=60.0)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    rows, tally = [], collections.Counter()
    for case in family(Ns=tuple(args.vehicles)):
        t = time.perf_counter()
        opts = VerifyOptions.of(conditions=(case.condition,), time_limit_s=args.time_limit, strategy=args.strategy)
        res = verify_certificate(Certificate.model_validate(case.doc), opts).conditions[case.condition]
        elapsed = time.perf_counter() - t
        status = res.status.value
        # verified is right only with a true proven statement: its eps at most the exact limit
        eps = None if res.proven is None else res.proven.eps
        wrong = (status == "verified" and (eps is None or eps > case.limit)) or (status == "violated" and case.holds)
        if status == "verified" and not case.holds:
            status = "verified (eps lowered below the limit)"
        if res.counterexample is not None and not violation(case, np.asarray(res.counterexample)) > 0.0:
            wrong = True
        N = case.doc["system"]["vehicles"]
        tally[(N, case.condition, "holds" if case.holds else "false", status, "WRONG" if wrong else "ok")] += 1
        rows.append(f"| {case.name} | {'true' if case.holds else 'false'} | {status} | {elapsed:.2f} |"
                    f"{' **WRONG**' if wrong else ''}")
        print(rows[-1], flush=True)
    lines = ["| N | condition | claim | verdict | judged | count |", "|---|---|---|---|---|---|"]
    lines += [f"| {k[0]} | {k[1]} | {k[2]} | {k[3]} | {k[4]} | {v} |" for k, v in sorted(tally.items())]
    text = "\n".join(lines)
    print(text)
    if args.out is not None:
        args.out.write_text(f"# Separable limit family ({args.strategy})\n\n{text}\n\n| case | claim | verdict | s |\n"
                            "|---|---|---|---|\n" + "\n".join(rows) + "\n")


if __name__ == "__main__":
    main()
