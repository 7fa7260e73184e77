"""The largest leader bound a compositional proof certifies at any N, beside its physics ceiling (issue 30).

``python bench/robust_compositional.py CERT [--steps K] [--out OUT]``

CERT: a separable certificate (its own ``leader_accel_max`` is ignored).  The nominal proof runs once
(``verify`` without a leader bound: its rho and proven eps); then a bisection on a_max (K steps, default 24)
solves only the leader part (``verifier.strategies.compositional.robust.solve_leader_part``: one MILP in (z, a_0),
whatever N is) against ``c_1 gamma <= eps rho``; an upper bracket where the float64 search of
``search_counterexample`` finds a state of S and an a_0 leaving S (the invariance of this S fails there, the
proof's bound or not); and the physics ceiling of the linearised loop (``verifier.claims.disturbance_gain``).
``--out``: CERT with ``leader_accel_max`` the certified bound rounded down to 3 significant digits, verified
here in full (the time is printed and written to its metadata).

``python bench/robust_compositional.py simulate CERT --rho RHO [--steps T]``: adversarial leaders on CERT's own
``leader_accel_max`` (constant +-a_max, bang-bang every 5, 20, 80, 320 steps), T steps (default 400) of the
float64 closed loop from 64 states of vehicle 1 alone and 64 of vehicle N alone on ``c_j W = rho`` and 200
seeded random states pulled onto ``V = rho``: the largest ``V(x(k)) / rho`` (<= 1: none left S).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from verifier.claims.disturbance_gain import ceiling, leader_gains
from verifier.compiled.separable_problem import SeparableProblem
from verifier.model.certificate_io import parse_certificate
from verifier.options import VerifyOptions
from verifier.strategies.compositional.robust import search_counterexample, solve_leader_part
from verifier.verify import verify_certificate


def _round_down(a: float, digits: int = 3) -> float:
    if not a > 0.0:
        return 0.0
    e = math.floor(math.log10(a)) - digits + 1
    return math.floor(a / 10.0 ** e) * 10.0 ** e


def simulate(path: str, rho: float, steps: int) -> int:
    """The ``simulate`` command (module doc)."""
    import numpy as np

    from verifier.strategies.compositional.robust import _ray_states, f_leader

    cert = parse_certificate(json.loads(Path(path).read_text()))
    sp = SeparableProblem.from_certificate(cert)
    a = float(cert.system.leader_accel_max or 0.0)  # type: ignore[union-attr]
    rays = np.linspace(-np.pi, np.pi, 64, endpoint=False)
    X = np.random.default_rng(1).uniform(sp.lower, sp.upper, size=(200, sp.state_dim))
    X = np.vstack([_ray_states(sp, rho, 0, rays), _ray_states(sp, rho, sp.vehicles - 1, rays),
                   X * (rho / sp.V(X))[:, None] * (1.0 - 1e-9)])
    leaders = {"+a": 0, "-a": -1} | {f"bang-bang every {P}": P for P in (5, 20, 80, 320)}
    worst = 0.0
    for name, period in leaders.items():
        Y, top = X.copy(), 0.0
        for k in range(steps):
            sign = 1.0 if period == 0 else -1.0 if period < 0 else (1.0 if (k // period) % 2 == 0 else -1.0)
            Y = f_leader(sp, Y, np.full(Y.shape[0], sign * a))
            top = max(top, float(sp.V(Y).max()) / rho)
        print(f"{name:22s} max V/rho {top:.6f}")
        worst = max(worst, top)
    print(f"{path}: a_max {a:g} m/s^2, {X.shape[0]} starts on V = rho, {steps} steps: worst V/rho {worst:.6f}")
    return 0 if worst <= 1.0 else 1


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "simulate":
        sim = argparse.ArgumentParser(description="adversarial leaders from the level of S")
        sim.add_argument("cert")
        sim.add_argument("--rho", type=float, required=True)
        sim.add_argument("--steps", type=int, default=400)
        a = sim.parse_args(argv[1:])
        return simulate(a.cert, a.rho, a.steps)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cert")
    parser.add_argument("--steps", type=int, default=24)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    doc = json.loads(Path(args.cert).read_text())
    doc["system"].pop("leader_accel_max", None)
    nominal = parse_certificate(doc)
    options = VerifyOptions.of(workers=1)
    t0 = time.perf_counter()
    report = verify_certificate(nominal, options)
    t_nominal = time.perf_counter() - t0
    roa, dec = report.region_of_attraction, report.conditions["decrease"]
    if not report.verified or roa is None or dec.proven is None or dec.proven.eps is None:
        print(f"{args.cert}: the nominal proof gives no region with a rate; nothing to search", file=sys.stderr)
        return 3
    sp = SeparableProblem.from_certificate(nominal)
    rho, eps, c1 = roa.rho, dec.proven.eps, float(sp.weights[0])
    g = leader_gains(sp.controller, sp.dt, sp.lower, sp.upper)
    top = ceiling(g.gains, sp.lower, sp.upper)

    def proves(a: float) -> bool:
        part = solve_leader_part(sp, a, options, None)
        return part.upper_bound is not None and c1 * part.upper_bound <= eps * rho

    t1 = time.perf_counter()
    lo, hi = 0.0, top
    for _ in range(args.steps):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if proves(mid) else (lo, mid)
    t_bisect = time.perf_counter() - t1
    refuted = None
    a = max(lo, 1e-12)
    while a <= 4.0 * top:  # the smallest a_max (doubling from the certified one) with a float64 counterexample
        if search_counterexample(sp, a, rho, None) is not None:
            refuted = a
            break
        a *= 2.0
    print(f"{args.cert}: N = {sp.vehicles}, rho = {rho:.6g}, eps = {eps:.6g}, c_1 = {c1:.6g}, vehicle 1's level "
          f"rho / c_1 = {rho / c1:.4g} (nominal proof {t_nominal:.1f} s)")
    print(f"largest certified a_max {lo:.4g} m/s^2 (bisection, {args.steps} leader MILPs, {t_bisect:.1f} s); "
          f"S = {{V <= rho}} refuted (float64 counterexample) at a_max = "
          + ("none found" if refuted is None else f"{refuted:.4g}") + " m/s^2")
    print(f"physics ceiling of the linearised loop {top:.4g} m/s^2 (u = {g.K[0]:.4g} e_p + {g.K[1]:.4g} e_v; the gain "
          f"grows with N: vehicle 1 {g.gains[0]:.4g}, vehicle {sp.vehicles} {g.gains[-1]:.4g} m per m/s^2); "
          f"certified / ceiling = {lo / top:.3g}")
    if args.out:
        a_cert = _round_down(lo)
        out = json.loads(Path(args.cert).read_text())
        out["system"]["leader_accel_max"] = a_cert
        cert = parse_certificate(out)
        t2 = time.perf_counter()
        full = verify_certificate(cert, options)
        t_full = time.perf_counter() - t2
        meta = out.setdefault("metadata", {})
        meta["verified"] = bool(full.verified)
        meta["robust_compositional"] = {
            "command": f"python bench/robust_compositional.py {args.cert} --steps {args.steps} --out {args.out}",
            "leader_accel_max": a_cert, "bisection_bound": lo, "refuted_at": refuted, "rho": rho, "eps": eps,
            "physics_ceiling": top, "gain_vehicle_1": float(g.gains[0]), "gain_vehicle_N": float(g.gains[-1]),
            "start_scale": None if full.region_of_attraction is None else full.region_of_attraction.start_scale,
            "verify_time_s": t_full}
        Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
        s = None if full.region_of_attraction is None else full.region_of_attraction.start_scale
        print(f"{args.out}: leader_accel_max {a_cert:g} m/s^2, verified {full.verified}, s* = {s}, full verify "
              f"{t_full:.1f} s")
        return 0 if full.verified else 3
    return 0


if __name__ == "__main__":
    sys.exit(main())
