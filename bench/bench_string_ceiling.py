"""The string-stability ceiling q* against what the verifier certifies with the impulse storage (issue 23).

Two tables, written to ``bench/results/string_ceiling.{json,md}``:

* **rows** (``--rows``): per controller K x box x eps2, the N-vehicle certificate of
  ``trainer.impulse_storage.build`` (the construction's decay, then ``--steps`` bisection steps with the
  whole compositional proof): q* (``verifier.claims.string_ceiling.q_star``), the certified followers' q and
  vehicle 1's, the level ratio ``c_N / c_1``, rho, the start allowance (m, m/s) of vehicle 1 and N, and
  the wall time of the build (every verification included).
* **clamp** (``--clamp-study``): where the clamp is active.  Per controller, the largest box
  ``s x`` the paper's box on which the followers' pair MILPs (vehicle 2, whose predecessor has vehicle
  1's box, and vehicles 3..N) still prove ``q >= --q-target`` for the impulse storage: bisection on s
  (``--box-steps`` steps) in ``[s0, 1.25 s0]`` from the clamp-inactive scale ``s0 = u_max / (2 |K|_1)``
  (followers' box ``(2 s, 2 s)``).

    python -m bench.bench_string_ceiling --vehicles 100 --steps 1 --clamp-study
    python -m bench.bench_string_ceiling --rows --clamp-study --out bench/results/string_ceiling_clamp
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from trainer.impulse_storage import build, impulse_storage, paper_box_scaled, storage_layers, weights
from trainer.separable import PAPER_BOX, linear_controller, separable_doc
from verifier.claims.string_ceiling import q_star, start_allowances
from verifier.compiled.problem import CompiledNetwork
from verifier.compiled.separable_parts import Part
from verifier.compiled.separable_problem import SeparableProblem
from verifier.model.certificate import Certificate
from verifier.options import VerifyOptions
from verifier.results import Status
from verifier.strategies.compositional.milps import solve_part

ROOT = Path(__file__).resolve().parents[1]
ROWS = [  # (K, box: 'paper' or a half-width, eps2)
    ((1.2, 8.0), 0.5, 0.005),
    ((1.2, 8.0), 0.5, 0.002),
    ((0.7, 8.9), 0.5, 0.002),
    ((0.7, 8.9), 0.5, 0.005),
    ((0.04, 2.4), "paper", 0.001),
]
CLAMP = [((1.2, 8.0), 0.002), ((0.7, 8.9), 0.002), ((0.04, 2.4), 0.001)]
U_MAX = 5.0


def _box(spec: str | float) -> tuple[list[float], list[float]]:
    if spec == "paper":
        return PAPER_BOX
    b = float(spec)
    return [-b] * 4, [b] * 4


def row(k: tuple[float, float], box: str | float, eps2: float, vehicles: int, steps: int,
        options: VerifyOptions) -> dict:
    """One certificate: the figures of the module doc."""
    started = time.perf_counter()
    res = build(vehicles, k, U_MAX, _box(box), eps2, steps=steps, options=options)
    wall = time.perf_counter() - started
    c = np.asarray(res.doc["lyapunov"]["weights"])
    roa = res.report.region_of_attraction
    out = {"K": list(k), "box": box, "eps2": eps2, "vehicles": vehicles, "q_star": res.q_star,
           "construction_q": res.construction_decay, "q": res.decay, "lead_q": res.lead_decay,
           "q_over_q_star": res.decay / res.q_star, "level_ratio": float(c[-1] / c[0]),
           "verified": res.report.verified, "wall_s": round(wall, 1),
           "pair_s": {p.name: round(p.solve_time_s, 2) for r in res.report.conditions.values()
                      for p in (r.parts or []) if p.kind == "pair"}}
    if roa is not None:
        lo, hi = np.asarray(res.doc["region"]["lower"]), np.asarray(res.doc["region"]["upper"])
        W = CompiledNetwork.from_model(Certificate.model_validate(res.doc).lyapunov.network)
        allow = start_allowances(roa.rho, c, W,
                                 np.minimum(-lo, hi).reshape(-1, 2))
        out.update(rho=roa.rho, allowance_1=[allow[0].metres, allow[0].mps],
                   allowance_N=[allow[-1].metres, allow[-1].mps])
    return out


def followers_hold(k: tuple[float, float], eps2: float, scale: float, q: float, options: VerifyOptions) -> bool:
    """The followers' pair MILPs (vehicle 2 and vehicles 3..) of the impulse storage on the paper's box x
    ``scale`` prove decay ``q``."""
    s = impulse_storage(k, 0.1, eps2)
    w_layers, h_layers = storage_layers(s, 0.0)
    doc = separable_doc(4, w_layers, h_layers, weights(4, q, q), linear_controller(k, U_MAX),
                        paper_box_scaled(scale), 1e-6, eps2)
    sp = SeparableProblem.from_certificate(Certificate.model_validate(doc))
    for part in sp.parts:
        if part.kind == "pair" and 1 not in part.vehicles and 4 not in part.vehicles:
            res = solve_part(sp, Part("pair", part.vehicles, part.pred, part.box, q=q), options, 1e-7, 300.0,
                             cutoff=True)
            if res.status is not Status.VERIFIED:
                return False
    return True


def clamp_study(k: tuple[float, float], eps2: float, q_target: float, box_steps: int,
                options: VerifyOptions) -> dict:
    """Bisection on the paper box's scale s for the largest s whose followers prove ``q_target``."""
    started = time.perf_counter()
    inactive = U_MAX / (2.0 * float(np.abs(k).sum()))  # followers' box (2 s, 2 s)
    out = {"K": list(k), "eps2": eps2, "q_star": q_star(k, 0.1, eps2), "q_target": q_target,
           "clamp_inactive_scale": inactive}
    if out["q_star"] < q_target:
        out.update(largest_scale=None, wall_s=0.0, note="q* < target")
        return out
    lo, hi = 0.0, 1.25 * inactive  # the bound: q <= q* - max_box (1 - u_max / |K z|)
    if followers_hold(k, eps2, inactive, q_target, options):
        lo = inactive
    else:
        hi = inactive
    for _ in range(box_steps):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if followers_hold(k, eps2, mid, q_target, options) else (lo, mid)
    out.update(largest_scale=lo, failed_scale=hi, largest_box_followers_m=2.0 * lo,
               wall_s=round(time.perf_counter() - started, 1))
    return out


def markdown(rows: list[dict], clamp: list[dict]) -> str:
    lines = [] if not rows else [
        "| K | box (followers) | eps2 | q* | certified q (followers) | q / q* | vehicle 1's q | level ratio "
        "c_N / c_1 | allowance vehicle 1 (m, m/s) | allowance vehicle N (m, m/s) | build time |",
        "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        box = "paper `[-2, 2]^2`" if r["box"] == "paper" else f"`[-{r['box']}, {r['box']}]^2`"
        a1, aN = r.get("allowance_1", [float("nan")] * 2), r.get("allowance_N", [float("nan")] * 2)
        lines.append(f"| ({r['K'][0]:g}, {r['K'][1]:g}) | {box} | {r['eps2']:g} | {r['q_star']:.5f} | {r['q']:.5f} "
                     f"| {r['q_over_q_star']:.5f} | {r['lead_q']:.5f} | {r['level_ratio']:.3g} | "
                     f"{a1[0]:.3g}, {a1[1]:.3g} | {aN[0]:.3g}, {aN[1]:.3g} | {r['wall_s']:.0f} s |")
    if clamp:
        lines += ["" if rows else "# the clamp study",
                  "| K | eps2 | q* | target q | clamp-inactive scale | largest scale proven | first scale failed "
                  "| time |",
                  "|---|---|---|---|---|---|---|---|"]
        for c in clamp:
            lines.append(f"| ({c['K'][0]:g}, {c['K'][1]:g}) | {c['eps2']:g} | {c['q_star']:.4f} | {c['q_target']:g} "
                         f"| {c['clamp_inactive_scale']:.4f} | {c.get('largest_scale') or 0:.4f} | "
                         f"{c.get('failed_scale') or 0:.4f} "
                         f"| {c['wall_s']:.0f} s |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.bench_string_ceiling", description=__doc__.split("\n\n")[0])
    p.add_argument("--vehicles", type=int, default=100)
    p.add_argument("--steps", type=int, default=1, help="bisection steps on q above the construction's")
    p.add_argument("--rows", type=int, nargs="*", default=None, help="indices into ROWS (default: all)")
    p.add_argument("--clamp-study", action="store_true")
    p.add_argument("--q-target", type=float, default=0.95)
    p.add_argument("--box-steps", type=int, default=6)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "string_ceiling")
    args = p.parse_args(argv)
    options = VerifyOptions.of(threads=args.threads)
    chosen = ROWS if args.rows is None else [ROWS[i] for i in args.rows]
    rows = []
    for k, box, eps2 in chosen:
        rows.append(row(k, box, eps2, args.vehicles, args.steps, options))
        print(json.dumps(rows[-1]), flush=True)
    clamp = []
    if args.clamp_study:
        for k, eps2 in CLAMP:
            clamp.append(clamp_study(k, eps2, args.q_target, args.box_steps, options))
            print(json.dumps(clamp[-1]), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps({"rows": rows, "clamp": clamp}, indent=1) + "\n")
    args.out.with_suffix(".md").write_text(markdown(rows, clamp))
    print(markdown(rows, clamp))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
