"""Verify walls of the joint-polytope claim (issue 30) against the product set on the same set.

``python -m bench.robust_polytope_walls CERT [CERT ...] [--out FILE]``: for every CERT with a product set
(``robust_set.kind: vehicle_polytopes``), the same set written as a joint polytope of block rows (vehicle i's
polygon ``C z <= b_i`` on columns 2i-2, 2i-1; ``verifier.model.joint_polytope``), and both verified
(``verify_certificate``, one worker, no attack time): verdicts, margins, walls.  The two claims are the same
mathematical statement on such a set, so their verdicts must agree; the wall is the price of the coupled MILP.
``--closed-form N ...``: the tests' lambda-contractive polytopes of a linear loop at those N, the claim's wall.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from verifier.claims.robust_polytope import PolytopeCheck
from verifier.claims.robust_polytope_proof import polytope_results
from verifier.claims.robust_set import ROBUST_SET_INVARIANCE
from verifier.model.certificate import Certificate
from verifier.options import VerifyOptions
from verifier.verify import verify_certificate


def block_rows(doc: dict) -> dict:
    """The certificate document with its product set written as a joint polytope (module doc)."""
    C = np.asarray(doc["robust_set"]["facets"], dtype=np.float64)
    b = np.asarray(doc["robust_set"]["offsets"], dtype=np.float64)
    n, m = b.shape
    rows = np.zeros((n * m, 2 * n))
    for i in range(n):
        rows[i * m: (i + 1) * m, 2 * i: 2 * i + 2] = C
    return {**doc, "robust_set": {"kind": "polytope", "facets": rows.tolist(), "offsets": b.reshape(-1).tolist()}}


def measure(doc: dict, options: VerifyOptions) -> dict:
    """One verify: its wall [s], the two robust conditions' verdicts and margins, s*."""
    t0 = time.perf_counter()
    cert = Certificate.model_validate(doc)
    t1 = time.perf_counter()
    report = verify_certificate(cert, options)
    wall = time.perf_counter() - t0
    inv, box = report.conditions["robust_set_invariance"], report.conditions["robust_set_in_box"]
    rs = report.guarantee.robust_set if report.guarantee is not None else None
    return {"kind": doc["robust_set"]["kind"], "validate_s": t1 - t0, "wall_s": wall, "verified": report.verified,
            "invariance": inv.status.value, "margin": inv.upper_bound, "in_box": box.status.value,
            "invariance_s": inv.solve_time_s, "milps": inv.subproblems, "binaries": inv.binaries,
            "start_scale": None if rs is None else rs.start_scale}


def closed_form(n: int, factor: float, options: VerifyOptions) -> dict:
    """The tests' lambda-contractive P of the linear loop k = (4, 6) at N = n (``tests/verifier/
    test_robust_polytope.py``), at ``factor`` times its closed-form threshold a*: the claim alone."""
    from tests.verifier.test_robust_polytope import GAINS, _a_star, _contractive, _doc

    k = GAINS["fast"]
    t0 = time.perf_counter()
    C, b = _contractive(n, k, 0.97)
    built = time.perf_counter() - t0
    doc = _doc(C, b, n, k, factor * _a_star(C, b, n, k))
    t0 = time.perf_counter()
    check = PolytopeCheck.from_certificate(Certificate.model_validate(doc))
    r = polytope_results(check, options, None)[ROBUST_SET_INVARIANCE]
    return {"cert": f"closed_form_n{n}", "facets": int(C.shape[0]), "factor": factor, "build_s": built,
            "claim_s": time.perf_counter() - t0, "invariance": r.status.value, "milps": r.subproblems}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.robust_polytope_walls", description=__doc__.split("\n")[0])
    parser.add_argument("certs", nargs="*")
    parser.add_argument("--closed-form", type=int, nargs="*", default=[], metavar="N",
                        help="also the tests' closed-form P at these N, at 0.99 and 1.01 of a* (the claim alone)")
    parser.add_argument("--out", type=Path, default=None, help="write the rows as JSON here")
    args = parser.parse_args(argv)
    options = VerifyOptions.of(workers=1, attack_time_s=0.0)
    rows = []
    for n in args.closed_form:
        for factor in (0.99, 1.01):
            rows.append(closed_form(n, factor, options))
            print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in rows[-1].items()),
                  flush=True)
    for path in args.certs:
        doc = json.loads(Path(path).read_text())
        for variant in (doc, block_rows(doc)):
            row = {"cert": Path(path).name, **measure(variant, options)}
            rows.append(row)
            print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()),
                  flush=True)
    if args.out is not None:
        args.out.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
