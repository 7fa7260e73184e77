"""The linear front of issue 31: what any linear law u = k_p e_p + k_v e_v reaches on a scenario.

For a grid of (k_p, k_v), clamped to +-``--clamp`` m/s^2 (or unbounded with ``--clamp 0``), simulate the
scenario (``platoon.simulator``, the same fleet and noise for every law) and record the spacing RMSE and
RMS jerk (means over vehicles) and the collisions.  Printed: for each jerk budget the best collision-free
law (``platoon.pareto.FRONT_GAINS`` is read off this), and, with ``--noise-split``, the same law without
noise (what of the RMSE and the jerk the noise causes).  Written: ``--out`` JSON with every grid point.
With ``--dead-zones D...`` every law is also run as ``u = dz(k_p e_p + k_v e_v, D)`` (``dz(z, D) = z -
clip(z, -D, D)`` [m/s^2], then the clamp): the simplest nonlinear law of the kind the trained controllers
learned, for each D, and the front is taken over (k_p, k_v, D).  With ``--core-slopes R...`` the dead zone
keeps R times the slope inside it, ``u = z - (1 - R) clip(z, -D, D)`` (the soft core of
``trainer.model.soft_core_init``; R = 0 is the hard dead zone), and the front is taken over (k_p, k_v, D, R).

    python bench/linear_front.py --trials 2 --seed 1 --out bench/results/linear_front.json
    python bench/linear_front.py --kp 1.1 2 0.1 --kv 7.5 10 0.25 --dead-zones 0 0.1 0.2 0.3 0.4 0.6 --out F
    python bench/linear_front.py --trials 10 --seed 0 --kp 0.6 1.2 0.2 --kv 8 11 1 --dead-zones 0.3 0.45 0.6 0.8 \
        --core-slopes 0.2 0.3 0.5 --out F
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from platoon.controllers.base import ControllerSource, FeedbackController
from platoon.controllers.linear import LinearFeedback
from platoon.metrics import evaluate_rollout
from platoon.scenarios import get_scenario
from platoon.simulator import simulate
from trainer.model.soft_core_init import soft_core

BUDGETS = (7.0, 9.0, 11.0, 13.0, 15.0, 20.0, 40.0)
"""RMS jerk budgets [m/s^3] of the printed front."""


class DeadZoneFeedback(FeedbackController):
    """``u = clip(z - (1 - r) clip(z, -dead, dead), bounds)`` [m/s^2], ``z = k . x``: a linear law whose slope
    is ``r`` times smaller for ``|z| <= dead`` (``r = 0``: it ignores that band)."""

    def __init__(self, gains: tuple[float, float], dead: float, bounds: tuple[float, float] | None,
                 core_slope: float = 0.0):
        super().__init__()
        self.gains, self.dead, self.bounds = np.asarray(gains, dtype=np.float64), dead, bounds
        self.core_slope = core_slope
        self.name = f"deadzone:{gains[0]:g},{gains[1]:g},{dead:g}" + (f",{core_slope:g}" if core_slope else "")

    def accel(self, x: np.ndarray) -> np.ndarray:
        u = soft_core(x @ self.gains, self.dead, self.core_slope)
        return u if self.bounds is None else np.clip(u, *self.bounds)

    @property
    def source(self) -> ControllerSource:
        return ControllerSource(spec=self.name, description="dead-zone linear law (bench only)")


def law(kp: float, kv: float, dead: float, bounds: tuple[float, float] | None,
        core_slope: float = 0.0) -> FeedbackController:
    if dead == 0:
        return LinearFeedback((kp, kv), bounds=bounds)
    return DeadZoneFeedback((kp, kv), dead, bounds, core_slope)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper-100")
    ap.add_argument("--trials", type=int, default=2)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--clamp", type=float, default=5.0, help="u_max [m/s^2]; 0: unbounded")
    ap.add_argument("--kp", type=float, nargs=3, default=(0.3, 3.0, 0.1), metavar=("LO", "HI", "STEP"))
    ap.add_argument("--kv", type=float, nargs=3, default=(3.0, 12.0, 0.25), metavar=("LO", "HI", "STEP"))
    ap.add_argument("--noise-split", action="store_true", help="also run each front law without noise")
    ap.add_argument("--dead-zones", type=float, nargs="+", default=(0.0,), metavar="D",
                    help="dead zones D [m/s^2] of u = dz(k . x, D) (default: 0, the linear laws)")
    ap.add_argument("--core-slopes", type=float, nargs="+", default=(0.0,), metavar="R",
                    help="with --dead-zones: the slope kept inside each dead zone, 0 <= R < 1 (default: 0)")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    if any(not 0.0 <= r < 1.0 for r in args.core_slopes):
        ap.error(f"--core-slopes must be in [0, 1), got {args.core_slopes}")
    scen = get_scenario(args.scenario)
    bounds = None if args.clamp == 0 else (-args.clamp, args.clamp)
    kps = np.arange(args.kp[0], args.kp[1] + 1e-9, args.kp[2])
    kvs = np.arange(args.kv[0], args.kv[1] + 1e-9, args.kv[2])
    start = time.perf_counter()
    rows = []
    for kp in kps:
        for kv in kvs:
            for dead in args.dead_zones:
                for r in (args.core_slopes if dead else (0.0,)):
                    m = evaluate_rollout(simulate(scen, law(kp, kv, dead, bounds, r), args.trials, args.seed))
                    rows.append({"kp": round(float(kp), 6), "kv": round(float(kv), 6), "dead": dead, "core": r,
                                 "rmse": m.rmse_spacing_mean, "jerk": m.rms_jerk_mean,
                                 "collisions": m.collisions})
    wall = time.perf_counter() - start
    print(f"{args.scenario}: {len(rows)} laws, {args.trials} trials, seed {args.seed}, clamp {args.clamp:g}, "
          f"{wall:.0f} s")
    print("jerk budget  k_p    k_v    dead   core   spacing RMSE [m]  RMS jerk [m/s^3]" +
          ("  without noise: RMSE, jerk" if args.noise_split else ""))
    safe = [r for r in rows if r["collisions"] == 0]
    front = []
    for budget in BUDGETS:
        within = [r for r in safe if r["jerk"] <= budget]
        if not within:
            continue
        best = min(within, key=lambda r: r["rmse"])
        front.append({"budget": budget, **best})
        line = (f"{budget:11g}  {best['kp']:<5g}  {best['kv']:<5g}  {best['dead']:<5g}  {best['core']:<5g}  "
                f"{best['rmse']:16.4f}  {best['jerk']:16.3f}")
        if args.noise_split:
            clean = evaluate_rollout(simulate(scen.with_overrides(noise_scale=0.0),
                                              law(best["kp"], best["kv"], best["dead"], bounds, best["core"]),
                                              1, args.seed))
            best["rmse_no_noise"], best["jerk_no_noise"] = clean.rmse_spacing_mean, clean.rms_jerk_mean
            line += f"  {clean.rmse_spacing_mean:.4f}, {clean.rms_jerk_mean:.3f}"
        print(line)
    if args.out:
        args.out.write_text(json.dumps({"scenario": args.scenario, "trials": args.trials, "seed": args.seed,
                                        "clamp": args.clamp, "wall_seconds": wall, "front": front, "grid": rows},
                                       indent=1) + "\n")


if __name__ == "__main__":
    main()
