"""Certificates whose V spreads over many decades, monolithic, prove mode: verdicts and wall times of one
tree (the level-set and block-box plans, ``verifier.strategies.level_set`` and ``verifier.strategies.block_box``,
against the
tree before them).

Cases (all with a closed-form answer): the separable twins ``separable_case(N, kind)`` expanded into one
network (weights ``q^(i-1)``, q about 0.011), and ``V = ||T x||_1`` platoons whose vehicle blocks are
weighted ``0.02^(i-1)`` (``platoon_lyapunov_transform(N, coupling=0.02)``), eps1 half its limit, eps2 2e-3
below (holds) or above (fails) ``1 - ||T M T^-1||_1``.  The attack is off (``attack_time_s = 0``) so the
MILPs decide.  Results go to ``bench/results/level_set_LABEL.json`` and ``.md``.

    PYTHONPATH=. python bench/bench_level_set.py --label after
    PYTHONPATH=/path/to/old/tree python bench/bench_level_set.py --label before
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from verifier.compiled.linear import PAPER_GAINS
from verifier.compiled.separable_problem import expand
from verifier.model.certificate import Certificate
from verifier.model.known_cases import (
    induced_l1,
    l1_lyapunov_layers,
    linear_controller_layers,
    platoon_closed_loop,
    platoon_lyapunov_transform,
    separable_case,
)
from verifier.options import VerifyOptions
from verifier.verify import verify_certificate

ROOT = Path(__file__).resolve().parents[1]


def spread_certificate(vehicles: int, holds: bool, coupling: float = 0.02, dt: float = 0.1) -> Certificate:
    """``V = ||T x||_1`` (blocks weighted ``coupling^(i-1)``), ``u_i = k^T x_i``, box 0.5, clamp 100."""
    T = platoon_lyapunov_transform(vehicles, dt, coupling=coupling)
    M = platoon_closed_loop(vehicles, dt)
    rate = induced_l1(T @ M @ np.linalg.inv(T))
    eps2 = (1.0 - rate) + (-2e-3 if holds else 2e-3)
    slope = 0.1
    doc = {
        "format": "lyapcert/v1",
        "system": {"kind": "platoon", "vehicles": vehicles, "dt": dt},
        "lyapunov": {"activation": {"kind": "leaky_relu", "negative_slope": slope},
                     "layers": l1_lyapunov_layers(T, slope)},
        "controller": {"activation": {"kind": "leaky_relu", "negative_slope": slope},
                       "layers": linear_controller_layers(np.asarray([PAPER_GAINS]), slope),
                       "output_bounds": {"lower": [-100.0], "upper": [100.0]}},
        "region": {"lower": [-0.5] * (2 * vehicles), "upper": [0.5] * (2 * vehicles)},
        "eps1": 0.5 / induced_l1(np.linalg.inv(T)), "eps2": eps2,
    }
    return Certificate.model_validate(doc)


def cases() -> list[tuple[str, Certificate, str]]:
    """(name, certificate, expected verdict)."""
    out = []
    for n in (4, 5):
        for kind, want in (("holds", "verified"), ("decrease-fails", "violated")):
            out.append((f"twin-N{n}-{kind}", expand(separable_case(n, kind).certificate), want))
    for n in (3, 4, 5):
        for holds in (True, False):
            out.append((f"spread0.02-N{n}-{'holds' if holds else 'fails'}", spread_certificate(n, holds),
                        "verified" if holds else "violated"))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--label", required=True)
    ap.add_argument("--time-limit", type=float, default=120.0)
    args = ap.parse_args()
    rows = []
    for name, cert, want in cases():
        started = time.perf_counter()
        report = verify_certificate(cert, VerifyOptions.of(strategy="monolithic", attack_time_s=0.0,
                                                           time_limit_s=args.time_limit))
        wall = time.perf_counter() - started
        conds = report.conditions
        rows.append({"case": name, "expected": want, "verified": report.verified, "wall_s": round(wall, 2),
                     **{f"{k}_status": v.status.value for k, v in conds.items()},
                     **{f"{k}_s": round(v.solve_time_s, 2) for k, v in conds.items()}})
        print(rows[-1], flush=True)
    out = ROOT / "bench" / "results"
    out.mkdir(parents=True, exist_ok=True)
    (out / f"level_set_{args.label}.json").write_text(json.dumps(rows, indent=1))
    lines = ["| case | expected | positivity | decrease | report verified | wall s |", "|---|---|---|---|---|---|"]
    lines += [f"| {r['case']} | {r['expected']} | {r['positivity_status']} ({r['positivity_s']} s) | "
              f"{r['decrease_status']} ({r['decrease_s']} s) | {r['verified']} | {r['wall_s']} |" for r in rows]
    (out / f"level_set_{args.label}.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
