"""Adversarial leaders against a coupled robust polytope (issue 30): ``python bench/robust_joint_sim.py FILE``.

Run with ``PYTHONPATH=.``. FILE: a certificate with ``robust_set`` of kind ``polytope`` (``trainer.robust_joint``).
Starts: every corner of ``s* * box`` (s* = the largest s with ``s * box`` inside P, recomputed here) and points of
P found by LPs in random directions and in every facet's direction (pulled 1e-9 inside). Leaders, each ``|a_0| <=
a_max``: constant +-a_max, bang-bang at periods 2, 5, 10, 20, 50 and 100 steps (both signs), seeded random +-a_max,
and the worst-case sequence of the linearisation for the last vehicle's spacing error
(``verifier.claims.disturbance_gain.worst_leader``). The exact clamped loop (float64) for ``--steps`` steps; prints
the largest ``max_j (c_j . x - b_j) / b_j`` seen (<= 0: never left P), the largest |state| / box half-width and the
smallest spacing error [m], as a markdown row.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import linprog

from trainer.forms.joint_oracle import JointLoop
from trainer.forms.joint_polytope import closed_loop, start_scale_of
from verifier.claims.disturbance_gain import linearisation, worst_leader
from verifier.compiled.problem import CompiledNetwork
from verifier.model.certificate import ControllerNetwork


def starts(C: np.ndarray, b: np.ndarray, hw: np.ndarray, s: float, directions: int, seed: int) -> np.ndarray:
    """Corners of ``s * box`` (at most 2^12 of them) and LP extreme points of P (shape (k, 2N))."""
    n = C.shape[1]
    corners = np.array(list(itertools.product((-1.0, 1.0), repeat=n))[: 2 ** 12]) * hw * s
    rng = np.random.default_rng(seed)
    D = np.vstack([rng.normal(size=(directions, n)), C])
    pts = []
    for d in D:
        res = linprog(-d, A_ub=C, b_ub=b, bounds=[(None, None)] * n, method="highs")
        if res.status == 0:
            pts.append(res.x * (1.0 - 1e-9))
    return np.vstack([corners * (1.0 - 1e-9), np.array(pts)])


def leaders(loop: JointLoop, hw: np.ndarray, steps: int, seed: int) -> list[tuple[str, np.ndarray]]:
    """The leader sequences of the module doc (each shape (steps,), m/s^2)."""
    a = loop.a_max
    t = np.arange(steps)
    out = [("constant +", np.full(steps, a)), ("constant -", np.full(steps, -a))]
    for period in (2, 5, 10, 20, 50, 100):
        wave = np.where((t // period) % 2 == 0, a, -a)
        out += [(f"bang-bang {period}", wave), (f"bang-bang {period} -", -wave)]
    rng = np.random.default_rng(seed)
    out += [(f"random {k}", rng.choice([-a, a], steps)) for k in range(4)]
    K, _ = linearisation(loop.net, hw[:2])
    F, _ = closed_loop(K, loop.vehicles, loop.dt, loop.matrices)
    e = loop.matrices[2]
    h = np.array([(np.linalg.matrix_power(F, k) @ e)[2 * loop.vehicles - 2] for k in range(min(steps, 300))])
    worst = worst_leader(h, a)
    out.append(("worst-case (linearised)", np.concatenate([worst, np.full(steps - len(worst), 0.0)])))
    out.append(("worst-case, then hold", np.concatenate([worst, np.full(steps - len(worst), worst[-1])])))
    return out


def simulated_limit(loop: JointLoop, hw: np.ndarray, steps: int, seed: int, rel: float = 1e-2) -> float:
    """The largest s (bisection to ``rel``) for which no trajectory from a corner of ``s * box`` (at most 2^12)
    under ``leaders`` leaves the box: what simulation allows (an upper estimate of any certificate's s*)."""
    n = 2 * loop.vehicles
    corners = np.array(list(itertools.product((-1.0, 1.0), repeat=n))[: 2 ** 12]) * hw
    seqs = [seq for _, seq in leaders(loop, hw, steps, seed)]

    def stays(s: float) -> bool:
        for seq in seqs:
            X = corners * s
            for a0 in seq:
                X = loop.step(X, a0)
                if np.any(np.abs(X) > hw):
                    return False
        return True

    lo, hi = 0.0, 1.0
    if stays(hi):
        return hi
    while hi - lo > rel:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stays(mid) else (lo, mid)
    return lo


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("certificate", type=Path)
    p.add_argument("--steps", type=int, default=600)
    p.add_argument("--directions", type=int, default=200, help="random LP directions for points of P")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--limit", type=float, metavar="A_MAX",
                   help="instead: the simulated limit of s at this leader bound (any platoon certificate)")
    args = p.parse_args(argv)
    doc = json.loads(args.certificate.read_text())
    if args.limit is not None:
        net = CompiledNetwork.from_model(ControllerNetwork.model_validate(doc["controller"]))
        loop = JointLoop(net, int(doc["system"]["vehicles"]), float(doc["system"]["dt"]), args.limit)
        hw = np.asarray(doc["region"]["upper"], dtype=np.float64)
        started = time.perf_counter()
        s = simulated_limit(loop, hw, args.steps, args.seed)
        print(f"| {args.certificate.name} | N = {loop.vehicles} | a_max {args.limit:g} | simulated limit of s "
              f"(corners of s * box, every leader, {args.steps} steps, none leaves the box): {s:.3f} | "
              f"{time.perf_counter() - started:.1f} s |")
        return 0
    rs = doc.get("robust_set") or {}
    if rs.get("kind") != "polytope":
        print(f"error: {args.certificate}: no robust_set of kind polytope", file=sys.stderr)
        return 2
    C, b = np.asarray(rs["facets"], dtype=np.float64), np.asarray(rs["offsets"], dtype=np.float64)
    net = CompiledNetwork.from_model(ControllerNetwork.model_validate(doc["controller"]))
    system = doc["system"]
    loop = JointLoop(net, int(system["vehicles"]), float(system["dt"]), float(system["leader_accel_max"]))
    hw = np.asarray(doc["region"]["upper"], dtype=np.float64)
    s = start_scale_of(C, b, hw)
    started = time.perf_counter()
    X0 = starts(C, b, hw, s, args.directions, args.seed)
    worst, reach, gap, runs = -np.inf, 0.0, np.inf, 0
    for _, seq in leaders(loop, hw, args.steps, args.seed):
        X = X0.copy()
        for a0 in seq:
            X = loop.step(X, a0)
            worst = max(worst, float(np.max((X @ C.T - b) / b)))
            reach = max(reach, float(np.max(np.abs(X) / hw)))
            gap = min(gap, float(X[:, 0::2].min()))
        runs += len(X0)
    print("| file | N | a_max | s* | starts | leaders x starts | steps | max (c.x - b) / b | max |x| / box | "
          "min spacing error [m] | wall [s] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    print(f"| {args.certificate.name} | {loop.vehicles} | {loop.a_max:g} | {s:.4f} | {len(X0)} | {runs} | "
          f"{args.steps} | {worst:.3g} | {reach:.4f} | {gap:.4f} | {time.perf_counter() - started:.1f} |")
    return 0 if worst <= 1e-9 else 1


if __name__ == "__main__":
    sys.exit(main())
