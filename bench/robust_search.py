"""How large a robust claim certifies (issue 30): searches with the verifier, and adversarial leaders in simulation.

``python bench/robust_search.py level CERT --a-max A [--lo L --hi H --steps K]``: the largest level rho (and its
s*) at which the verifier proves CERT's V robustly invariant for ``|a_0| <= A`` (bisection on rho, every
step a full verification of the certificate with ``leader_accel_max = A`` and ``claim.rho = rho``).

``python bench/robust_search.py accel CERT [--hi H --steps K]``: the largest a_max the verifier proves at
CERT's own rho (bisection on a_max).

``python bench/robust_search.py polytope --vehicles N --gains KP KV --start-scale S``: the largest a_max at which
``trainer.robust_set``'s construction (the maximal robust invariant polytope of the linear loop) still has
s* >= S (bisection on a_max; the construction's claim, to be verified: ``python -m trainer.robust_set``).

``python bench/robust_search.py simulate CERT [--steps T] [--start-scale S]``: adversarial leaders from the
corners of CERT's proven ``s* box`` (and 200 seeded random points of it): constant ``+-a_max``, bang-bang
``+-a_max`` switching every P steps (P = 5, 10, 20, 40, 80) and seeded random +-a_max sequences, T steps
(default 600, 60 s) of the certificate's closed loop in float64 (``Problem.f_disturbed``).  It prints the
largest ``V(x(k)) / rho``, how many states left the box, and the smallest spacing error (and gap with a
headway).  ``--start-scale``: the s* a ``verify`` run reported (default: verify here first).

``python bench/robust_search.py figure --vehicles N --gains KP KV --out PNG``: certified s* (the construction,
then the verifier) and the simulated limit against a_max (0.25 to 2.5 m/s^2), one figure.

``python bench/robust_search.py ultimate CERT --rate R [--lo L --hi H --steps K]``: the smallest inner level (a
share of CERT's rho, bisection) at which the verifier proves the ultimate bound ``claim.ultimate: {level, rate: R}``
(``verifier.claims.guarantee``); then the adversarial leaders below from the proven s* box for ``k* + 600`` steps,
and V's largest value after step ``k*`` against U's level ``rho_u``.  ``--out FILE``: the certificate at that level.

``python bench/robust_search.py limit CERT``: the simulated physics limit: the largest s (bisection) from which
none of those leaders drives a start (the corners of ``s * box`` and 200 random points) out of the box.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from trainer.robust_set import RobustSetConfig, robust_forms, start_scale_of
from trainer.robust_set import certificate as robust_certificate
from verifier.compiled.problem import Problem
from verifier.model.certificate import Certificate
from verifier.model.certificate_io import CertificateError, load_certificate, parse_certificate
from verifier.options import VerifyOptions
from verifier.verify import verify_certificate

PERIODS = (5, 10, 20, 40, 80)
RANDOM_LEADERS = 8
RANDOM_STARTS = 200


def _with(cert: Certificate, a_max: float, rho: float) -> Certificate:
    doc = json.loads(cert.model_dump_json(exclude_none=True))
    doc["system"]["leader_accel_max"] = a_max
    doc["claim"] = {"kind": "sublevel", "rho": rho}
    return parse_certificate(doc)


def _verified(cert: Certificate, options: VerifyOptions) -> tuple[bool, float | None, float]:
    t0 = time.perf_counter()
    report = verify_certificate(cert, options)
    roa = report.region_of_attraction
    return report.verified, None if roa is None else roa.start_scale, time.perf_counter() - t0


def _bisect(lo: float, hi: float, steps: int, make, options: VerifyOptions, what: str) -> float:
    best = None
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        ok, s, dt = _verified(make(mid), options)
        print(f"{what} = {mid:.6g}: {'verified' if ok else 'NOT verified'}, s* {s}, {dt:.1f} s", flush=True)
        if ok:
            lo, best = mid, (mid, s)
        else:
            hi = mid
    print(f"largest certified {what}: {lo:.6g}" + ("" if best is None else f" (s* {best[1]:.4g})"))
    return lo


def simulate(cert: Certificate, steps: int, start_scale: float | None = None, tail_from: int | None = None) -> dict:
    """The adversarial leaders of the module doc from the proven s* box (``start_scale``: s* as a ``verify``
    run reported it, None: verify here first); returns the worst numbers (``tail_from``: also V's largest value
    and the largest |spacing error| from that step on)."""
    problem = Problem.from_certificate(cert)
    gap = None
    if start_scale is None:
        report = verify_certificate(cert, VerifyOptions.of(attack_time_s=0.0))
        roa = report.region_of_attraction
        if not report.verified or roa is None or not roa.start_scale:
            raise SystemExit("the certificate is not verified with a start set: nothing to simulate")
        start_scale, rho = roa.start_scale, roa.rho
        gap = None if report.guarantee is None else report.guarantee.min_gap_m
    else:
        assert cert.claim is not None
        rho = cert.claim.rho
    s, n = start_scale, problem.state_dim
    a = float(cert.system.leader_accel_max or 0.0)
    corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * n, indexing="ij")).reshape(n, -1).T if n <= 12 else None
    rng = np.random.default_rng(0)
    starts = rng.uniform(s * problem.lower, s * problem.upper, size=(RANDOM_STARTS, n))
    if corners is not None:
        starts = np.vstack([corners * s * problem.upper, starts])
    k = np.arange(steps)
    leaders = {"constant +a": np.full(steps, a), "constant -a": np.full(steps, -a)}
    for p in PERIODS:
        leaders[f"bang-bang {p}"] = a * np.where((k // p) % 2 == 0, 1.0, -1.0)
        leaders[f"bang-bang {p} (-)"] = -leaders[f"bang-bang {p}"]
    for r in range(RANDOM_LEADERS):
        leaders[f"random {r}"] = a * rng.choice([-1.0, 1.0], size=steps)
    p_dim = 1 if problem.disturbance is None else problem.disturbance.bound.shape[0]
    worst_ratio, left, min_spacing, tail_V, tail_spacing = 0.0, 0, np.inf, 0.0, 0.0
    lower, upper = problem.lower, problem.upper
    for seq in leaders.values():
        X = starts.copy()
        for step, a0 in enumerate(seq, start=1):
            D = np.zeros((len(X), p_dim))
            D[:, 0] = a0
            X = problem.f_disturbed(X, D)
            worst_ratio = max(worst_ratio, float(problem.V(X).max() / rho))
            if tail_from is not None and step >= tail_from:
                tail_V = max(tail_V, float(problem.V(X).max()))
                tail_spacing = max(tail_spacing, float(np.abs(X[:, 0::2]).max()))
            left += int(np.sum(~np.all(np.logical_and(lower <= X, upper >= X), axis=1)))
            min_spacing = min(min_spacing, float(X[:, 0::2].min()))
    out = {"start_scale": s, "rho": rho, "a_max": a, "starts": len(starts), "leaders": len(leaders),
           "steps": steps, "max_V_over_rho": worst_ratio, "states_outside_box": left,
           "min_spacing_error_m": min_spacing}
    if tail_from is not None:
        out |= {"tail_from_step": tail_from, "max_V_after": tail_V, "max_abs_spacing_error_after_m": tail_spacing}
    if cert.system.headway is not None:
        out["min_gap_m"] = cert.system.headway + min_spacing
        out["guaranteed_min_gap_m"] = gap
    return out


def _limit(cert: Certificate, steps: int, bisect: int) -> float:
    """The simulated limit (``limit``): the largest s whose starts no adversarial leader drives out of the box."""
    lo, hi = 0.0, 1.0
    for _ in range(bisect):
        mid = 0.5 * (lo + hi)
        left = simulate(cert, steps, mid)["states_outside_box"]
        print(f"  s = {mid:.4f}: {left} states outside the box", flush=True)
        lo, hi = (mid, hi) if left == 0 else (lo, mid)
    return lo


def figure(vehicles: int, gains: tuple[float, float], a_values: list[float], out: str, bisect: int) -> None:
    """Certified s* (``trainer.robust_set`` + the verifier) and the simulated limit against a_max: a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = []
    for a in a_values:
        config = RobustSetConfig(vehicles=vehicles, a_max=a, gains=gains)
        try:
            cert = robust_certificate(robust_forms(config), config)
        except ValueError:
            rows.append((a, 0.0, None))
            continue
        ok, s, dt = _verified(cert, VerifyOptions.of(attack_time_s=0.0))
        s = (s or 0.0) if ok else 0.0
        limit = _limit(cert, 600, bisect)
        print(f"a_max = {a:g}: certified s* {s:.4f} ({dt:.1f} s), simulated limit {limit:.4f}", flush=True)
        rows.append((a, s, limit))
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot([r[0] for r in rows], [r[1] for r in rows], "o-", label="certified s* (verifier)")
    sim = [r for r in rows if r[2] is not None]
    ax.plot([r[0] for r in sim], [r[2] for r in sim], "s--", label="simulated limit (adversarial leaders)")
    ax.set_xlabel("leader bound a_max [m/s^2]")
    ax.set_ylabel("start scale s (fraction of the paper box)")
    ax.set_title(f"N = {vehicles}, u = clamp({gains[0]:g} e_p + {gains[1]:g} e_v, +-5)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    print(json.dumps({"vehicles": vehicles, "gains": gains, "rows": rows}))


def _with_ultimate(cert: Certificate, share: float, rate: float) -> Certificate:
    assert cert.claim is not None
    doc = json.loads(cert.model_dump_json(exclude_none=True))
    doc["claim"]["ultimate"] = {"level": share * cert.claim.rho, "rate": rate}
    return parse_certificate(doc)


def ultimate(cert: Certificate, rate: float, lo: float, hi: float, steps: int, out: str | None,
             options: VerifyOptions) -> int:
    """The ``ultimate`` search of the module doc: bisection on the level's share of rho, then the simulation."""
    best = None
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        t0 = time.perf_counter()
        report = verify_certificate(_with_ultimate(cert, mid, rate), options)
        u = None if report.guarantee is None else report.guarantee.ultimate
        ok = report.verified and u is not None and u.proven
        print(f"level = {mid:.6g} rho: {'verified' if ok else 'NOT verified'}"
              + (f", rho_u {u.rho_u:.4g}, {u.time_s:.4g} s, spacing [{min(u.spacing_min_m):.4g}, "
                 f"{max(u.spacing_max_m):.4g}] m" if ok and u is not None else "")
              + f" ({time.perf_counter() - t0:.1f} s)", flush=True)
        lo, hi = (lo, mid) if ok else (mid, hi)
        if ok:
            best = (mid, report)
    if best is None:
        print(f"no ultimate bound at rate {rate:g} verified in ({lo:g}, {hi:g}) rho", file=sys.stderr)
        return 1
    share, report = best
    u, roa = report.guarantee.ultimate, report.region_of_attraction  # type: ignore[union-attr]
    assert u is not None and u.steps is not None and roa is not None and roa.start_scale
    print(f"smallest certified level: {share:.6g} rho at rate {rate:g}")
    certified = _with_ultimate(cert, share, rate)
    sim = simulate(certified, u.steps + 600, roa.start_scale, tail_from=u.steps)
    print(json.dumps(sim | {"rho_u": u.rho_u, "max_V_after_over_rho_u": sim["max_V_after"] / u.rho_u,
                            "certified_spacing_m": [min(u.spacing_min_m), max(u.spacing_max_m)]}, indent=1))
    if out is not None:
        with open(out, "w") as fh:
            fh.write(certified.model_dump_json(exclude_none=True, indent=1) + "\n")
        print(f"wrote {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python bench/robust_search.py", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    lv = sub.add_parser("level")
    lv.add_argument("cert")
    lv.add_argument("--a-max", type=float, required=True)
    lv.add_argument("--lo", type=float, default=0.0)
    lv.add_argument("--hi", type=float, default=None, help="default: the certificate's rho")
    lv.add_argument("--steps", type=int, default=8)
    ac = sub.add_parser("accel")
    ac.add_argument("cert")
    ac.add_argument("--hi", type=float, default=4.0)
    ac.add_argument("--steps", type=int, default=8)
    po = sub.add_parser("polytope")
    po.add_argument("--vehicles", type=int, required=True)
    po.add_argument("--gains", type=float, nargs=2, default=(1.0, 2.0))
    po.add_argument("--start-scale", type=float, required=True)
    po.add_argument("--hi", type=float, default=8.0)
    po.add_argument("--spacing-max", type=float, default=0.0, help="every spacing error's bound [m] (0: 2 m)")
    po.add_argument("--steps", type=int, default=12)
    si = sub.add_parser("simulate")
    si.add_argument("cert")
    si.add_argument("--steps", type=int, default=600)
    si.add_argument("--start-scale", type=float, default=None, help="s* from a verify run (default: verify here)")
    ul = sub.add_parser("ultimate")
    ul.add_argument("cert")
    ul.add_argument("--rate", type=float, required=True)
    ul.add_argument("--lo", type=float, default=0.0, help="the level's lowest share of rho")
    ul.add_argument("--hi", type=float, default=1.0, help="the level's highest share of rho")
    ul.add_argument("--steps", type=int, default=6)
    ul.add_argument("--out", default=None)
    li = sub.add_parser("limit")
    li.add_argument("cert")
    li.add_argument("--steps", type=int, default=600)
    li.add_argument("--bisect", type=int, default=8)
    fi = sub.add_parser("figure")
    fi.add_argument("--vehicles", type=int, default=1)
    fi.add_argument("--gains", type=float, nargs=2, default=(1.0, 2.0))
    fi.add_argument("--a-max", type=float, nargs="+", default=[0.25, 0.5, 1.0, 1.5, 2.0, 2.5])
    fi.add_argument("--bisect", type=int, default=6)
    fi.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    options = VerifyOptions.of(attack_time_s=0.0)
    if args.command == "limit":  # the physics: the largest s from which no adversarial leader leaves the box
        lo = _limit(load_certificate(args.cert), args.steps, args.bisect)
        print(f"simulated limit: s = {lo:.4f} (no adversarial leader drives a start of s * box out of the box)")
        return 0
    if args.command == "figure":
        figure(args.vehicles, tuple(args.gains), args.a_max, args.out, args.bisect)
        return 0
    if args.command == "simulate":
        print(json.dumps(simulate(load_certificate(args.cert), args.steps, args.start_scale), indent=1))
        return 0
    if args.command == "polytope":
        lo, hi = 0.0, args.hi
        for _ in range(args.steps):
            mid = 0.5 * (lo + hi)
            try:
                config = RobustSetConfig(vehicles=args.vehicles, a_max=mid, gains=tuple(args.gains),
                                         spacing_max=args.spacing_max)
                s = start_scale_of(robust_forms(config), config)
            except ValueError:
                s = 0.0
            print(f"a_max = {mid:.6g}: construction s* {s:.4f}", flush=True)
            lo, hi = (mid, hi) if s >= args.start_scale else (lo, mid)
        print(f"largest a_max with construction s* >= {args.start_scale:g}: {lo:.6g} m/s^2")
        return 0
    cert = load_certificate(args.cert)
    if cert.claim is None:
        print("error: the search needs a sublevel certificate (claim: {kind: sublevel, rho})", file=sys.stderr)
        return 2
    if args.command == "ultimate":
        if not 0.0 < args.rate < 1.0 or not 0.0 <= args.lo < args.hi <= 1.0:
            print("error: --rate must lie in (0, 1) and 0 <= --lo < --hi <= 1 (shares of rho)", file=sys.stderr)
            return 2
        try:
            return ultimate(cert, args.rate, args.lo, args.hi, args.steps, args.out, options)
        except CertificateError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
    if args.command == "level":
        hi = cert.claim.rho if args.hi is None else args.hi
        _bisect(args.lo, hi, args.steps, lambda r: _with(cert, args.a_max, r), options, "rho")
    else:
        _bisect(0.0, args.hi, args.steps, lambda a: _with(cert, a, cert.claim.rho), options, "a_max")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
