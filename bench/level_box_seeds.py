"""Issue 34: the level-set plan's tree in the sampled outer box and in the box at the level set's extents,
over HiGHS random seeds (node counts swing by 2x to 40x across seeds, so one run says little).

For each certificate, box and seed: the default ``verify`` with one worker (so no race: one box only), the
decrease's nodes, status and ``proven`` statement.  ``sampled`` is the box of step 1 of
``verifier.strategies.level_box`` (the tightening step skipped), ``tight`` the tightened box (today's
default with one worker).  Printed per certificate and box: the nodes per seed, their median and range, and
whether every run proved the same statement.

    python bench/level_box_seeds.py --cert checkpoints/platoon_n3.json --cert checkpoints/platoon_n5.json \\
        --cert checkpoints/perf_n3.json --seeds 7 --out bench/results/level_box_seeds.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import verifier.solvers.highs_backend as highs_backend  # noqa: E402
import verifier.strategies.level_box as level_box  # noqa: E402
from verifier.model.certificate_io import load_certificate  # noqa: E402
from verifier.options import VerifyOptions  # noqa: E402
from verifier.verify import verify_certificate  # noqa: E402

_new_highs = highs_backend._new_highs
_tightened = level_box._tightened


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cert", action="append", type=Path, required=True)
    ap.add_argument("--seeds", type=int, default=7)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "level_box_seeds.json")
    args = ap.parse_args()
    seed = [0]

    def seeded():  # every HiGHS model of the run gets this seed
        h = _new_highs()
        h.setOptionValue("random_seed", seed[0])
        return h

    highs_backend._new_highs = seeded
    rows = []
    print(f"# {subprocess.run(['uptime'], capture_output=True, text=True).stdout.strip()}", flush=True)
    for path in args.cert:
        cert = load_certificate(path)
        for box in ("sampled", "tight"):
            level_box._tightened = _tightened if box == "tight" else (lambda p, lo, hi, b, *rest: b)
            nodes, statements = [], set()
            for s in range(args.seeds):
                seed[0] = s
                r = verify_certificate(cert, VerifyOptions.of(workers=1)).conditions["decrease"]
                nodes.append(r.nodes)
                statements.add(f"{r.status.value}: {r.proven.statement if r.proven else ''}")
            row = {"certificate": path.stem, "box": box, "nodes": nodes, "median": statistics.median(nodes),
                   "min": min(nodes), "max": max(nodes), "statements": sorted(statements)}
            rows.append(row)
            print(f"{path.stem:12s} {box:8s} nodes {nodes} median {row['median']} ({row['min']} to {row['max']}); "
                  f"{len(statements)} distinct verdict/statement", flush=True)
    level_box._tightened = _tightened
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"command": " ".join(sys.argv[1:]), "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
