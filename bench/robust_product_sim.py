"""The robust product-set guarantee checked in simulation (issue 30): adversarial leaders never take the platoon
out of the certificate's ``robust_set``.

``PYTHONPATH=. python bench/robust_product_sim.py CERT [CERT ...] [--steps T] [--max-starts M] [--json OUT]
[--figure PNG] [--curve A [A ...]]``

For every CERT with a ``robust_set`` (``bench/robust_product_set.py``: P, s*, the loop in float64), T steps (default:
600, 60 s, longer where the linearised loop's impulse response needs more to reach 99.9 % of its l1 norm, at
most 6000) of the certificate's model from

* the corners of ``s* box`` (all 2^(2N) for N <= 5; else 256 seeded corners and the 4 corners of one vehicle at a
  time, the others at 0), the vertices of P_i one vehicle at a time (all vehicles for N <= 10, else a spread of
  them) and 64 seeded points whose every vehicle sits on a vertex of its P_i, 200 seeded points uniform in P, the
  origin; beyond N = 10 (or with ``--max-starts M``) a seeded subsample of 48 (M) of them, every group keeping its
  share, the origin kept (a trajectory step costs about 70 us at N = 100 with 40 facets);
* under the leaders constant ``+-a_max``, bang-bang ``+-a_max`` switching every 5, 10, 20, 40, 80 steps (both
  signs), 8 seeded random ``+-a_max`` sequences, and the worst-case sequence of the linearisation for each
  vehicle's spacing error, ``a_0(j) = +-a_max sign(h_i(T - 1 - j))`` (``verifier.claims.disturbance_gain``: it
  drives ``e_p,i(T)`` of the linearised loop to ``+-a_max sum_t |h_i(t)|``; every vehicle for N <= 10 or with
  ``--worst-all``, else a spread: 1, 2, 3, 5, 10, 20, 50, ..., N).

Reported per vehicle and overall: the largest ``max_j (c_j . x_i - b_ij) / b_ij`` over steps 1..T (<= 0: the
trajectory never left P; a ratio above 1e-9 counts as leaving), the smallest spacing error [m] (and the gap
``headway + e_p`` where a headway is declared), how many states left the region box.  Exit 1 when any trajectory
left P (the message names the vehicle, the step, the leader and the start), 2 on bad input.

``--figure PNG``: spacing-error envelopes (min and max over the starts) of vehicles 1, 2 and N against time under
vehicle i's worst-case leaders and the one that came closest to P's edge, with P_i's spacing bounds; with
``--curve A ...`` a last panel: the simulated limit (the largest s, bisection, such that from the corners of
``s * box`` no simulated leader of bound a takes a spacing error outside the box) against a, per controller,
beside each CERT's claimed ``(a_max, s*)``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a file: the repository root on the path, for ``bench.*``
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.robust_product_set import Loaded, Loop, ProductSet, load  # noqa: E402
from verifier.claims.disturbance_gain import gains, impulse_responses, linearisation  # noqa: E402

log = logging.getLogger(__name__)

PERIODS = (5, 10, 20, 40, 80)
RANDOM_LEADERS = 8
RANDOM_STARTS = 200
VERTEX_MIXES = 64
CORNER_SAMPLE = 256
TOL = 1e-9
"""A ratio ``(c . x - b) / b`` above this counts as leaving P (float64 roundoff of a start on P's boundary)."""
MIN_STEPS, MAX_STEPS, GAIN_SHARE = 600, 6000, 0.999
LARGE_N_STARTS = 48
"""The default number of starts beyond N = 10 (``--max-starts``)."""
CHUNK = 4_000_000
"""Floats in the largest array of a chunk of trajectories (trajectories x N x max(facets, hidden width, 16))."""


def spread(vehicles: int, limit: int = 10) -> list[int]:
    """Vehicle indices (0-based): all for ``vehicles <= limit``, else 1, 2, 3, 5, 10, 20, 50, ... and N."""
    if vehicles <= limit:
        return list(range(vehicles))
    picks = {0, 1, 2, vehicles - 1} | {v - 1 for v in (5, 10, 20, 50, 100, 200, 500, 1000) if v <= vehicles}
    return sorted(picks)


def impulse(loop: Loop) -> tuple[np.ndarray, np.ndarray, int] | None:
    """``(K, G, T99)``: the controller's gain at the origin, the l1 gains G_i (N,) [m per m/s^2] and the steps
    after which every tracked vehicle's partial sum reaches ``GAIN_SHARE`` of G_i; None where the linearised loop
    is not stable (logged)."""
    K, _ = linearisation(loop.controller, np.minimum(-loop.lower[0], loop.upper[0]))
    try:
        G, summed = gains(K, loop.dt, loop.vehicles)
    except ValueError as exc:
        log.warning("no worst-case leaders: %s", exc)
        return None
    h = impulse_responses(K, loop.dt, loop.vehicles, min(summed, 4 * MAX_STEPS))
    share = np.cumsum(np.abs(h), axis=0) / G
    T = int(max(np.argmax(share[:, i] >= GAIN_SHARE) if share[-1, i] >= GAIN_SHARE else len(h)
                for i in spread(loop.vehicles)) + 1)
    return K, G, T


def leaders(loop: Loop, steps: int, seed: int, K: np.ndarray | None,
            worst: list[int] | None = None) -> dict[str, np.ndarray]:
    """The module doc's leaders, name -> ``a_0`` sequence (steps,) [m/s^2]; ``worst``: the vehicles (0-based)
    whose worst-case sequences are added (None: ``spread``), none without the linearisation's gain ``K``."""
    a, k = loop.a_max, np.arange(steps)
    out = {"constant +a": np.full(steps, a), "constant -a": np.full(steps, -a)}
    for p in PERIODS:
        out[f"bang-bang {p} (+)"] = a * np.where((k // p) % 2 == 0, 1.0, -1.0)
        out[f"bang-bang {p} (-)"] = -out[f"bang-bang {p} (+)"]
    rng = np.random.default_rng(seed)
    for r in range(RANDOM_LEADERS):
        out[f"random {r}"] = a * rng.choice([-1.0, 1.0], size=steps)
    if K is not None:
        h = impulse_responses(K, loop.dt, loop.vehicles, steps)
        for i in spread(loop.vehicles) if worst is None else worst:
            out[f"worst-case v{i + 1} (+)"] = a * np.sign(h[::-1, i])
            out[f"worst-case v{i + 1} (-)"] = -out[f"worst-case v{i + 1} (+)"]
    return out


def corners(loop: Loop, s: float, seed: int) -> dict[str, np.ndarray]:
    """Corners of ``s * box``: all for N <= 5, else ``CORNER_SAMPLE`` seeded ones and one vehicle at a time."""
    N = loop.vehicles
    lo, hi = s * loop.lower, s * loop.upper
    if N <= 5:
        signs = np.array(np.meshgrid(*[[0, 1]] * (2 * N), indexing="ij")).reshape(2 * N, -1).T.reshape(-1, N, 2)
        return {"corners": np.where(signs == 1, hi, lo)}
    rng = np.random.default_rng(seed + 1)
    pick = rng.integers(0, 2, size=(CORNER_SAMPLE, N, 2))
    one = np.zeros((4 * N, N, 2))
    for i in range(N):
        for c, (p, v) in enumerate([(0, 0), (0, 1), (1, 0), (1, 1)]):
            one[4 * i + c, i] = (hi if p else lo)[i, 0], (hi if v else lo)[i, 1]
    return {"corners (sample)": np.where(pick == 1, hi, lo), "corners (one vehicle)": one}


def starts(loop: Loop, product: ProductSet, s: float, seed: int) -> dict[str, np.ndarray]:
    """The module doc's starts, group -> (count, N, 2), every one in P."""
    N, rng = loop.vehicles, np.random.default_rng(seed + 2)
    out = corners(loop, s, seed)
    verts = [product.vertices(i) for i in range(N)]
    one = [np.zeros((len(verts[i]), N, 2)) for i in spread(N)]
    for X, i in zip(one, spread(N), strict=True):
        X[:, i] = verts[i]
    out["vertices (one vehicle)"] = np.concatenate(one)
    mix = np.zeros((VERTEX_MIXES, N, 2))
    for i in range(N):
        mix[:, i] = verts[i][rng.integers(0, len(verts[i]), size=VERTEX_MIXES)]
    out["vertices (all vehicles)"] = mix
    out["uniform in P"] = product.sample(RANDOM_STARTS, rng)
    out["origin"] = np.zeros((1, N, 2))
    return out


@dataclass
class Outcome:
    """What a batch of trajectories did: per vehicle (N,) the largest ratio and where (``where``: (leader, start,
    step) indices), the smallest spacing error [m], how many states left the box, and how many
    states had a spacing error outside the box's spacing bounds; ``first_exit``: (step, vehicle, leader, start) of
    the earliest state outside P, or None; ``envelopes``: (leaders, steps + 1, len(tracked), 2) min and max of
    e_p over the starts; per start (S,) over every leader, step >= 1 and vehicle: ``start_ratio``, the largest
    ratio, and ``start_spacing``, the smallest e_p [m]."""

    ratio: np.ndarray
    where: np.ndarray
    min_spacing: np.ndarray
    outside_box: np.ndarray
    spacing_out: np.ndarray
    first_exit: tuple[int, int, int, int, float] | None
    envelopes: np.ndarray
    start_ratio: np.ndarray
    start_spacing: np.ndarray


def simulate(loop: Loop, product: ProductSet | None, X0: np.ndarray, seqs: np.ndarray,
             tracked: list[int]) -> Outcome:
    """Every start X0 (S, N, 2) under every leader ``seqs`` (L, T), vectorised over chunks of the L * S
    trajectories (leader-major; at most ``CHUNK`` floats in the largest array); ``product`` None: no ratio
    (``Outcome.ratio`` is -inf; the ratio counts from step 1, the starts being in P)."""
    S, N = X0.shape[:2]
    L, T = seqs.shape
    ratio, where = np.full(N, -np.inf), np.zeros((N, 3), dtype=np.int64)
    min_sp, out_box, sp_out = np.full(N, np.inf), np.zeros(N, dtype=np.int64), np.zeros(N, dtype=np.int64)
    env = np.empty((L, T + 1, len(tracked), 2))
    env[..., 0], env[..., 1] = np.inf, -np.inf
    first: tuple[int, int, int, int, float] | None = None
    s_ratio, s_sp = np.full(S, -np.inf), np.full(S, np.inf)
    width = N * max(16, 0 if product is None else len(product.facets), loop.controller_width)
    per = max(1, CHUNK // width)
    lo_p, hi_p = loop.lower[:, 0], loop.upper[:, 0]
    for r0 in range(0, L * S, per):
        rows = np.arange(r0, min(L * S, r0 + per))
        lead, start = rows // S, rows % S
        seg = np.flatnonzero(np.r_[True, lead[1:] != lead[:-1]])  # first row of every leader in the chunk
        ls = lead[seg]
        X = X0[start].copy()
        A0 = seqs[lead]
        row_ratio, row_sp = np.full(len(rows), -np.inf), np.full(len(rows), np.inf)
        for t in range(T + 1):
            if t > 0:
                X = loop.step(X, A0[:, t - 1])
            ep = X[..., 0]
            e = ep[:, tracked]
            env[ls, t, :, 0] = np.minimum(env[ls, t, :, 0], np.minimum.reduceat(e, seg, axis=0))
            env[ls, t, :, 1] = np.maximum(env[ls, t, :, 1], np.maximum.reduceat(e, seg, axis=0))
            min_sp = np.minimum(min_sp, ep.min(axis=0))
            out_box += loop.outside_box(X).sum(axis=0)
            sp_out += ((ep < lo_p * (1 + TOL)) | (ep > hi_p * (1 + TOL))).sum(axis=0)
            if t > 0:
                row_sp = np.minimum(row_sp, ep.min(axis=1))
            if product is None:
                continue
            r = product.ratio(X)
            if t == 0:  # the starts: in P by construction (roundoff on its boundary aside)
                if np.any(r > TOL):
                    raise ValueError(f"a start lies outside P (ratio {float(r.max()):.3g}): s* or P is wrong")
                continue
            row_ratio = np.maximum(row_ratio, r.max(axis=1))
            top = r.argmax(axis=0)
            best = r[top, np.arange(N)]
            better = best > ratio
            if np.any(better):
                ratio = np.where(better, best, ratio)
                where[better] = np.stack([lead[top[better]], start[top[better]], np.full(int(better.sum()), t)],
                                         axis=1)
            if (first is None or t < first[0]) and np.any(r > TOL):
                row, veh = np.argwhere(r > TOL)[0]
                first = (t, int(veh), int(lead[row]), int(start[row]), float(r[row, veh]))
        np.maximum.at(s_ratio, start, row_ratio)
        np.minimum.at(s_sp, start, row_sp)
    return Outcome(ratio, where, min_sp, out_box, sp_out, first, env, s_ratio, s_sp)


def subsample(groups: dict[str, np.ndarray], most: int, seed: int) -> dict[str, np.ndarray]:
    """At most ``most`` starts: the origin and a seeded uniform choice among the others, every group keeping
    its share (at least one start); ``most`` 0: all."""
    total = sum(len(g) for g in groups.values())
    if most <= 0 or total <= most:
        return groups
    rng, out = np.random.default_rng(seed + 3), {}
    for name, g in groups.items():
        keep = len(g) if name == "origin" else max(1, round(len(g) * (most - 1) / (total - 1)))
        out[name] = g[np.sort(rng.choice(len(g), size=min(keep, len(g)), replace=False))]
    return out


def default_max_starts(vehicles: int) -> int:
    """All starts (0) up to N = 10; beyond, ``LARGE_N_STARTS`` (the run stays minutes at N = 100)."""
    return 0 if vehicles <= 10 else LARGE_N_STARTS


def check(loaded: Loaded, steps: int | None, seed: int, max_starts: int | None = None,
          worst_all: bool = False) -> tuple[dict, Outcome, list[str], list[int]]:
    """Simulate one certificate (module doc): its report (a JSON-able dict), the outcome, the leaders' names and
    the tracked vehicles (0-based); ``max_starts``: ``subsample``'s bound (None: ``default_max_starts``);
    ``worst_all``: every vehicle's worst-case sequences (else ``spread``'s)."""
    loop, product = loaded.loop, loaded.product
    if product is None:
        raise ValueError("the certificate has no robust_set: nothing to check")
    s = product.start_scale(loop.lower.ravel(), loop.upper.ravel())
    lin = impulse(loop)
    T = steps if steps is not None else (MIN_STEPS if lin is None else min(MAX_STEPS, max(MIN_STEPS, lin[2])))
    named = leaders(loop, T, seed, None if lin is None else lin[0],
                    list(range(loop.vehicles)) if worst_all else None)
    most = default_max_starts(loop.vehicles) if max_starts is None else max_starts
    every = starts(loop, product, s, seed)
    groups = subsample(every, most, seed)
    X0 = np.concatenate(list(groups.values()))
    tracked = sorted({0, min(1, loop.vehicles - 1), loop.vehicles - 1})
    out = simulate(loop, product, X0, np.stack(list(named.values())), tracked)
    names, bounds = list(named), [product.spacing_bounds(i) for i in range(loop.vehicles)]
    group_of = np.repeat(list(groups), [len(g) for g in groups.values()])
    offset = np.cumsum([0] + [len(g) for g in groups.values()])

    def start_name(k: int) -> str:
        g = list(groups).index(group_of[k])
        return f"{group_of[k]} #{k - offset[g]}"

    rows = []
    for i in range(loop.vehicles):
        li, si, ti = (int(v) for v in out.where[i])
        row = {"vehicle": i + 1, "max_ratio": float(out.ratio[i]), "at": {"leader": names[li],
               "start": start_name(si), "step": ti}, "min_spacing_error_m": float(out.min_spacing[i]),
               "P_spacing_bounds_m": list(bounds[i]), "states_outside_box": int(out.outside_box[i])}
        if loop.headway is not None:
            row["min_gap_m"] = loop.headway + float(out.min_spacing[i])
        rows.append(row)
    by_group = {g: {"max_ratio": float(out.start_ratio[offset[k]:offset[k + 1]].max()),
                    "min_spacing_error_m": float(out.start_spacing[offset[k]:offset[k + 1]].min())}
                for k, g in enumerate(groups)}
    report = {"vehicles": loop.vehicles, "a_max": loop.a_max, "start_scale": s, "steps": T, "dt": loop.dt,
              "starts": {g: len(v) for g, v in groups.items()},
              "starts_before_subsample": sum(map(len, every.values())), "leaders": len(names),
              "trajectories": len(names) * len(X0), "max_ratio": float(out.ratio.max()),
              "left_P": out.first_exit is not None, "min_spacing_error_m": float(out.min_spacing.min()),
              "states_outside_box": int(out.outside_box.sum()), "per_vehicle": rows, "per_start_group": by_group}
    if lin is not None:
        report["linearisation"] = {"K": [float(v) for v in lin[0]], "l1_gain_m_per_ms2": [float(v) for v in lin[1]]}
    if loop.headway is not None:
        report["headway_m"], report["min_gap_m"] = loop.headway, loop.headway + report["min_spacing_error_m"]
        report["declared_min_gap_m"] = loop.min_gap
    if out.first_exit is not None:
        t, i, li, si, r = out.first_exit
        report["first_exit"] = {"vehicle": i + 1, "step": t, "time_s": t * loop.dt, "ratio": r, "leader": names[li],
                                "start": start_name(si), "x_start": X0[si].tolist()}
    return report, out, names, tracked


def simulated_limit(loop: Loop, a_max: float, steps: int, seed: int, bisect: int) -> float:
    """The largest s (bisection over [0, 1], ``bisect`` halvings) such that from the corners of ``s * box`` (and
    the origin) no leader of the module doc with bound ``a_max`` takes a spacing error outside the box."""
    loop = dataclasses.replace(loop, a_max=a_max)
    lin = impulse(loop)
    seqs = np.stack(list(leaders(loop, steps, seed, None if lin is None else lin[0]).values()))
    lo, hi = 0.0, 1.0
    for _ in range(bisect):
        mid = 0.5 * (lo + hi)
        X0 = np.concatenate([*corners(loop, mid, seed).values(), np.zeros((1, loop.vehicles, 2))])
        bad = int(simulate(loop, None, X0, seqs, [0]).spacing_out.sum())
        log.info("a_max %g, s = %.4f: %d spacing errors outside the box", a_max, mid, bad)
        lo, hi = (mid, hi) if bad == 0 else (lo, mid)
    return lo


def text(path: str, report: dict) -> str:
    """The report in words and a per-vehicle table (vehicles 1, 2, 3, 5, 10, ... and N beyond N = 10)."""
    starts = ", ".join(f"{k} {v}" for k, v in report["starts"].items())
    head = (f"{path}: N = {report['vehicles']}, a_max = {report['a_max']:g} m/s^2, s* = {report['start_scale']:.4g},"
            f" {report['steps']} steps ({report['steps'] * report['dt']:g} s), {sum(report['starts'].values())} "
            f"of {report['starts_before_subsample']} starts ({starts}), {report['leaders']} leaders, "
            f"{report['trajectories']} trajectories")
    gap = "headway_m" in report
    lines = [head, "", "| vehicle | max (c.x - b)/b | at (leader, start, step) | min e_p [m] | P_i's e_p range [m] |"
             + (" min gap [m] |" if gap else "") + " states outside box |", "|---" * (6 + gap) + "|"]
    for i in spread(report["vehicles"]):
        r = report["per_vehicle"][i]
        lo, hi = r["P_spacing_bounds_m"]
        lines.append(f"| {r['vehicle']} | {r['max_ratio']:.4g} | {r['at']['leader']}, {r['at']['start']}, "
                     f"{r['at']['step']} | {r['min_spacing_error_m']:.4f} | [{lo:.4f}, {hi:.4f}] |"
                     + (f" {r['min_gap_m']:.4f} |" if gap else "") + f" {r['states_outside_box']} |")
    if report["left_P"]:
        e = report["first_exit"]
        verdict = (f"LEFT P: vehicle {e['vehicle']} at step {e['step']} ({e['time_s']:g} s) under '{e['leader']}' "
                   f"from {e['start']} (ratio {e['ratio']:.3g} there); largest ratio {report['max_ratio']:.4g}")
    else:
        verdict = f"never left P (largest ratio {report['max_ratio']:.4g} <= {TOL:g})"
    tail = f"overall: {verdict}; smallest spacing error {report['min_spacing_error_m']:.4f} m"
    if gap:
        tail += f", smallest gap {report['min_gap_m']:.4f} m (headway {report['headway_m']:g} m"
        g = report["declared_min_gap_m"]
        tail += "" if g is None else f", declared minimum gap {g:g} m"
        tail += ")" + ("" if g is None or report["min_gap_m"] >= g else ": BELOW the declared minimum gap")
    groups = "; ".join(f"{g} {v['max_ratio']:.4g}, {v['min_spacing_error_m']:.4f} m"
                       for g, v in report["per_start_group"].items())
    return "\n".join([*lines, "", tail + f"; {report['states_outside_box']} states outside the region box",
                      f"per start group (largest ratio, smallest e_p after the start): {groups}"])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python bench/robust_product_sim.py", description=__doc__.split("\n")[0])
    parser.add_argument("certs", nargs="+", help="certificates with a robust_set")
    parser.add_argument("--steps", type=int, default=None, help="steps of dt (default: module doc)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-starts", type=int, default=None,
                        help=f"at most this many starts (0: all; default: all up to N = 10, else {LARGE_N_STARTS})")
    parser.add_argument("--worst-all", action="store_true",
                        help="the worst-case sequences of every vehicle (default: all up to N = 10, else a spread)")
    parser.add_argument("--json", default=None, help="write the reports here")
    parser.add_argument("--figure", default=None, help="a PNG: envelopes (and the --curve panel)")
    parser.add_argument("--curve", type=float, nargs="+", default=None, help="a_max values [m/s^2] for the limit")
    parser.add_argument("--curve-steps", type=int, default=MIN_STEPS)
    parser.add_argument("--bisect", type=int, default=7)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    if args.steps is not None and args.steps < 1:
        print("error: --steps must be >= 1", file=sys.stderr)
        return 2
    reports, failed, first = {}, False, None
    for path in args.certs:
        try:
            loaded = load(path)
            report, out, names, tracked = check(loaded, args.steps, args.seed, args.max_starts, args.worst_all)
        except ValueError as exc:
            print(f"error: {path}: {exc}" if not str(exc).startswith(path) else f"error: {exc}", file=sys.stderr)
            return 2
        print(text(path, report), flush=True)
        reports[path], failed = report, failed or report["left_P"]
        first = first or (path, loaded, report, out, names, tracked)
    curve = None
    if args.curve:
        from bench.robust_product_plot import curves

        curve = curves(args.certs, reports, args.curve, lambda loop, a: simulated_limit(
            loop, a, args.curve_steps, args.seed, args.bisect))
        for c in curve:
            print(f"simulated limit ({c['label']}): " + ", ".join(f"a_max {a:g}: s {s:.4f}" for a, s in c["rows"]))
    if args.figure:
        from bench.robust_product_plot import figure

        figure(args.figure, first, curve, reports)
    if args.json:
        Path(args.json).write_text(json.dumps({"reports": reports, "curve": curve}, indent=1))
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
