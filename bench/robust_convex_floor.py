"""How large must a convex robust invariant set be (issue 30)? ``python bench/robust_convex_floor.py CERT --a-max A
--start-scale S`` (run with ``PYTHONPATH=.``).

CERT: a platoon certificate with the box claim (its controller, N, dt and box; as ``trainer.robust_joint`` takes).
Every convex set S that contains ``s * box`` and is invariant for every leader ``|a_0| <= a_max`` (a joint
polytope, a product set, any convex sublevel set) contains every point built here, by induction: the corners of
``s * box``; a convex combination of two points of S; and ``f(x, +-a_max)`` of a point x of S (the clamped closed
loop in float64, ``trainer.forms.joint_oracle.JointLoop.step``).  Each round mixes random pairs of the kept points,
maps the mixtures ``--steps`` steps forward (the leader at ``+a_max`` on one half, ``-a_max`` on the other), and
keeps the points extreme in ``--directions`` random directions and along the axes (box-scaled); the kept points
are a subset of S's, so their extents are a **floor**: every such S reaches at least as far.

It prints, per round, how far the floor reaches along each coordinate (a share of the box's half-width).  A floor
beyond the box (a share above 1) means no convex robust invariant set inside the box contains ``s * box``: the
largest s* that any convex certificate can reach is below s (up to float64 rounding of the points, about 1e-15 of
the box).  A floor inside the box proves nothing either way: the smallest such S may still reach further (the
floor only holds points it has built).  ``--exact R``: after the sampled rounds, R rounds that ask HiGHS for the
worst convex combination instead of sampling one: for each of ``--exact-directions`` directions d (the axes and
random ones, box-scaled) the MILP ``max d . f(x, a_0)`` over ``x = sum_k lam_k v_k`` (lam >= 0, sum 1: the convex
hull of the kept points v_k, no facets needed), the clamp and the network by the verifier's encoding
(``verifier.encoding.conditions.encode_copy``); its lam is clipped to >= 0 and renormalised, x recomputed and mapped
in float64, and the image kept.  The solver's optimality is not needed for the floor: any convex combination of
kept points lies in S, so its image does too; the MILP only finds the combinations that sampling misses.
``--bisect K``: K bisection steps on s in ``[--low, --high]`` for the
largest s whose floor stays inside the box (an upper bound of every convex certificate's s* where the upper end's
floor leaves the box).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from trainer.forms.joint_oracle import JointLoop
from trainer.robust_product import DesignError, read_setting
from verifier.encoding.milp import Expr, MilpBuilder
from verifier.solvers.highs_backend import HighsSolver, SolveOptions, SolveStatus

ROUNDS = 30
STEPS = 3
DIRECTIONS = 4000
EXACT_DIRECTIONS = 64


def floor(loop: JointLoop, half_widths: np.ndarray, s: float, rounds: int = ROUNDS, steps: int = STEPS,
          directions: int = DIRECTIONS, seed: int = 0, report=None, exact: int = 0,
          exact_directions: int = EXACT_DIRECTIONS) -> tuple[np.ndarray, bool]:
    """The floor of the module doc: ``(extents (2N,) as shares of half_widths, left the box)``; ``report(round,
    kept points, extents)`` after every round (None: silent); ``exact`` rounds of the worst convex combination
    after the sampled ones.  Stops at the first round that leaves the box."""
    n = half_widths.shape[0]
    rng = np.random.default_rng(seed)
    kept = np.array(np.meshgrid(*[[-1.0, 1.0]] * n, indexing="ij")).reshape(n, -1).T * s * half_widths
    axes = np.vstack([np.eye(n), -np.eye(n)])
    ext = np.abs(kept / half_widths).max(axis=0)
    for k in range(rounds):
        m = 6 * len(kept)
        i, j = rng.integers(0, len(kept), (2, m))
        w = rng.random((m, 1))
        points = [kept]
        Y = np.vstack([kept, w * kept[i] + (1.0 - w) * kept[j]])
        for _ in range(steps):
            half = len(Y) // 2
            Y = np.vstack([loop.step(Y[:half], loop.a_max), loop.step(Y[half:], -loop.a_max)])
            points.append(Y)
        W = np.vstack(points)
        D = rng.standard_normal((directions, n))
        D = np.vstack([D / np.linalg.norm(D, axis=1, keepdims=True), axes])
        kept = W[np.unique(np.argmax((W / half_widths) @ D.T, axis=0))]
        ext = np.abs(kept / half_widths).max(axis=0)
        if report is not None:
            report(k, len(kept), ext)
        if ext.max() > 1.0:
            return ext, True
    for k in range(exact):
        D = rng.standard_normal((exact_directions, n))
        D = np.vstack([np.eye(n), -np.eye(n), D / np.linalg.norm(D, axis=1, keepdims=True)])
        images = hull_images(loop, kept, D / half_widths)
        W = np.vstack([kept, images])
        R = rng.standard_normal((directions, n))
        R = np.vstack([R / np.linalg.norm(R, axis=1, keepdims=True), D])
        kept = W[np.unique(np.argmax((W / half_widths) @ R.T, axis=0))]
        ext = np.abs(kept / half_widths).max(axis=0)
        if report is not None:
            report(rounds + k, len(kept), ext)
        if ext.max() > 1.0:
            return ext, True
    return ext, False


def hull_images(loop: JointLoop, V: np.ndarray, D: np.ndarray) -> np.ndarray:
    """For each direction d (rows of D, (m, 2N)): the image ``f(x, a_0)`` (float64) of the convex combination x
    of the rows of V (k, 2N) that HiGHS finds maximising ``d . f(x, a_0)`` (a_0 at the sign of d's leader share),
    (m', 2N): directions whose solve did not end optimal are skipped.  Every image is that of a convex combination
    of V's rows, whatever the solver's tolerances (module doc)."""
    e = loop.matrices[2]
    k, n = V.shape
    lo, hi = V.min(axis=0), V.max(axis=0)
    pad = 1e-9 * np.maximum(np.abs(lo), np.abs(hi)) + 1e-12
    builder = MilpBuilder()
    x = builder.add_vars(lo - pad, hi + pad)
    lam = builder.add_vars(np.zeros(k), np.ones(k))
    builder.add_constraints(x + lam.affine(V.T).scale(-1.0), 0.0, 0.0)
    builder.add_constraints(lam.affine(np.ones((1, k))), 1.0, 1.0)
    nxt = loop.encode_next(builder, x, lo - pad, hi + pad)
    milp = builder.build(Expr(np.zeros((1, builder.num_cols)), np.zeros(1)))
    cols = milp.num_cols
    results = HighsSolver().solve_objectives(milp, [(d @ nxt.padded(cols), float(d @ nxt.const)) for d in D],
                                             SolveOptions())
    out = []
    for d, r in zip(D, results, strict=True):
        if r.status is not SolveStatus.OPTIMAL or r.solution is None:
            continue
        w = np.clip(r.solution[n:n + k], 0.0, None)
        if not w.sum() > 0.0:
            continue
        point = (w / w.sum()) @ V
        out.append(loop.step(point, loop.a_max if d @ e >= 0.0 else -loop.a_max)[0])
    return np.array(out).reshape(-1, n)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python bench/robust_convex_floor.py", description=__doc__.split("\n\n")[0])
    p.add_argument("certificate", type=Path, help="a platoon certificate with the box claim")
    p.add_argument("--a-max", type=float, required=True, help="the leader bound [m/s^2]")
    p.add_argument("--start-scale", type=float, default=None, help="s: the floor at this start scale")
    p.add_argument("--bisect", type=int, default=0, help="bisection steps on s in [--low, --high] (instead of s)")
    p.add_argument("--low", type=float, default=0.05)
    p.add_argument("--high", type=float, default=1.0)
    p.add_argument("--rounds", type=int, default=ROUNDS)
    p.add_argument("--steps", type=int, default=STEPS, help="steps of the loop per round")
    p.add_argument("--directions", type=int, default=DIRECTIONS)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--exact", type=int, default=0, help="rounds of the worst convex combination by HiGHS (module doc)")
    p.add_argument("--exact-directions", type=int, default=EXACT_DIRECTIONS,
                   help="random directions per exact round (beside the axes)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.a_max < 0 or (args.start_scale is None) == (args.bisect <= 0):
        print("give --a-max >= 0 and exactly one of --start-scale S and --bisect K", file=sys.stderr)
        return 2
    try:
        setting = read_setting(args.certificate)
    except DesignError as exc:
        print(exc, file=sys.stderr)
        return 2
    hw = setting.half_widths.reshape(-1)
    loop = JointLoop(setting.loop.net, setting.vehicles, setting.loop.dt, args.a_max)
    names = [f"{q}{i + 1}" for i in range(setting.vehicles) for q in ("e_p", "e_v")]

    def run(s: float, verbose: bool) -> bool:
        started = time.perf_counter()

        def report(k: int, count: int, ext: np.ndarray) -> None:
            if verbose:
                reach = ", ".join(f"{a} {v:.3f}" for a, v in zip(names, ext, strict=True))
                print(f"round {k}: {count} points, reach {reach}", flush=True)

        ext, left = floor(loop, hw, s, args.rounds, args.steps, args.directions, args.seed, report, args.exact,
                          args.exact_directions)
        print(f"s = {s:.4g}: floor reaches {ext.max():.4f} of the box ({names[int(np.argmax(ext))]}) in "
              f"{time.perf_counter() - started:.1f} s: " + ("LEAVES the box: no convex robust invariant set inside "
                                                             "the box contains s * box" if left else
                                                             "inside the box (proves nothing)"), flush=True)
        return left

    if args.bisect <= 0:
        run(args.start_scale, True)
        return 0
    lo, hi = args.low, args.high
    if run(lo, False):
        print(f"the floor leaves the box already at s = {lo:g}")
        return 0
    if not run(hi, False):
        print(f"the floor stays inside the box up to s = {hi:g}: no bound from it")
        return 0
    for _ in range(args.bisect):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if run(mid, False) else (mid, hi)
    print(f"every convex robust invariant set inside the box containing s * box has s < {hi:.4g} "
          f"(the floor stays inside at {lo:.4g})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
