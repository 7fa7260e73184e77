"""Can learned_n1's controller be certified beyond N = 1 or robustly? The attempts of issue 31, reproducible.

``python bench/learned_beyond_n1.py separable --vehicles N [--eps2 E --h-modes S F] [--monolithic-weight C]``:
a separable document for N vehicles on the paper's box with learned_n1's controller (biased, dead zone),
``W`` = learned_n1's own V (it decreases for one vehicle at the rate 0.000908), the supply
``h = ||diag(S, F) T z||_1`` (T: the modal coordinates of the loop with k = (1.36, 8.75), learned_n1's slope
outside its dead zone), the pair decays certified by ``trainer.separable.decays`` (bisection on the pair
MILPs), weights ``c_{i+1} = 0.98 Q_i c_i`` and eps1 at half the proven positivity limit; then
``python -m verifier verify`` in-process (compositional) and the verdicts printed.
``--monolithic-weight C``: weights ``(1, C, C^2, ...)`` instead, verified with ``--strategy monolithic`` (V
expanded exactly, no supply needed).

``python bench/learned_beyond_n1.py robust-swap [--controller FILE] [--eps2 E]``: ``robust_start_n1.json``'s
polytope V, level rho = 0.89 and leader bound a_max = 1 m/s^2 with FILE's controller (default learned_n1's) in
place of (1.2, 8): verified in-process, the verdicts printed.  ``--controller checkpoints/perf_n1.json --eps2
0.0007 --out checkpoints/robust_perf_n1.json`` made that certificate.

``--out FILE`` writes the document tried (not a certificate unless the printout says verified).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from trainer.separable import PAPER_BOX, decays, positivity_eps1, separable_doc, weights_from_decays  # noqa: E402
from verifier.model.certificate import Certificate  # noqa: E402
from verifier.model.known_cases import l1_lyapunov_layers, modal_transform  # noqa: E402
from verifier.options import VerifyOptions  # noqa: E402
from verifier.verify import verify_certificate  # noqa: E402

LEARNED = ROOT / "checkpoints" / "learned_n1.json"
ROBUST = ROOT / "checkpoints" / "robust_start_n1.json"
OUTSIDE_SLOPE = (1.36, 8.75)
"""learned_n1's gains outside its dead zone (checkpoints/README.md), for h's modal coordinates."""


def separable(vehicles: int, eps2: float, h_modes: tuple[float, float], weight: float | None) -> dict:
    """The module doc's separable document (weights by the pair MILPs, or ``weight^(i-1)``)."""
    learned = json.loads(LEARNED.read_text())
    h_layers = l1_lyapunov_layers(np.diag(h_modes) @ modal_transform(0.1, OUTSIDE_SLOPE), 0.1)
    w_layers = learned["lyapunov"]["layers"]

    def doc(c: np.ndarray) -> dict:
        return separable_doc(vehicles, w_layers, h_layers, c, learned["controller"], PAPER_BOX, 1e-3, eps2, slope=0.1)

    if weight is None:
        t0 = time.perf_counter()
        groups = decays(doc(np.ones(vehicles)))
        print(f"certified pair decays {groups} ({time.perf_counter() - t0:.1f} s)")
        c = weights_from_decays(vehicles, groups, 0.02)
    else:
        c = weight ** np.arange(vehicles, dtype=np.float64)
    out = doc(c)
    out["eps1"] = positivity_eps1(out)
    print(f"weights {c.tolist()}, eps1 {out['eps1']:.3g}")
    return out


def robust_swap(eps2: float, controller: Path = LEARNED) -> dict:
    """robust_start_n1's V, rho and a_max with ``controller``'s controller (a lyapcert/v1 file)."""
    doc = json.loads(ROBUST.read_text())
    doc["controller"] = json.loads(controller.read_text())["controller"]
    doc["eps2"] = eps2
    doc["metadata"] = {"verified": False, "robust_swap": {
        "command": "python bench/learned_beyond_n1.py robust-swap " + " ".join(sys.argv[2:]),
        "lyapunov_from": "checkpoints/robust_start_n1.json", "controller_from": str(controller)}}
    return doc


def report(doc: dict, strategy: str) -> bool:
    """Verify ``doc`` in-process and print each condition's verdict and message."""
    t0 = time.perf_counter()
    rep = verify_certificate(Certificate.model_validate(doc), VerifyOptions.of(strategy=strategy))
    print(f"{'verified' if rep.verified else 'NOT verified'} in {time.perf_counter() - t0:.1f} s ({strategy})")
    for name, cond in rep.conditions.items():
        print(f"  {name}: {cond.status.value}, max violation {cond.max_violation}, at {cond.counterexample}: "
              f"{cond.message}")
        for part in getattr(cond, "parts", None) or []:
            print(f"    {part.name}: {part.status.value}, q {part.q}, worst {part.worst_value}, tol {part.tolerance}")
    return rep.verified


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="what", required=True)
    se = sub.add_parser("separable")
    se.add_argument("--vehicles", type=int, default=2)
    se.add_argument("--eps2", type=float, default=0.0005)
    se.add_argument("--h-modes", type=float, nargs=2, default=(0.1, 1.0))
    se.add_argument("--monolithic-weight", type=float, default=None)
    se.add_argument("--out", type=Path)
    ro = sub.add_parser("robust-swap")
    ro.add_argument("--eps2", type=float, default=0.001)
    ro.add_argument("--controller", type=Path, default=LEARNED)
    ro.add_argument("--out", type=Path)
    args = p.parse_args(argv)
    if args.what == "separable":
        doc = separable(args.vehicles, args.eps2, tuple(args.h_modes), args.monolithic_weight)
        strategy = "auto" if args.monolithic_weight is None else "monolithic"
    else:
        doc, strategy = robust_swap(args.eps2, args.controller), "auto"
    if args.out is not None:
        args.out.write_text(json.dumps(doc, indent=2) + "\n")
    return 0 if report(doc, strategy) else 1


if __name__ == "__main__":
    raise SystemExit(main())
