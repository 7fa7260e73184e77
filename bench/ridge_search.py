"""The ridge-core search of issue 31: a static law below the linear front at a jerk budget, with a certifiable core.

The family (``trainer.model.soft_core_init.ridge_core``): ``u = clamp(k_p e_p + k_v e_v - C clip(cos(t) e_p +
sin(t) e_v, -D, D), +-5 m/s^2)``: large-signal gains ``(k_p, k_v)``, small-signal gains ``(k_p - C cos t, k_v - C sin
t)``; the search keeps the small-signal position gain in ``[--core-kp LO HI]`` (positive: a unique equilibrium and
a linear core that a Lyapunov function can certify) and the small-signal velocity gain >= 2.  Two stages, both on
the *training* noise (``--seed``, default 1; ``evaluate`` reports seed 0):

1. ``--draws`` random laws (2 trials each) in the box of ``RANGES``; the best collision-free one within
   ``--jerk-budget`` starts
2. ``--local`` Gaussian steps (``LOCAL_STEP``, 4 trials each) from the best so far, kept where they are collision-free,
   within ``--local-budget`` and better.

``--guard-leader-seeds S...`` keeps, in either stage, only laws also collision-free under the guide loss's
random-pulse leaders of those seeds (2 trials each; ``bench/bench_controllers.RandomPulseProfile``; default none).
``--guard-min-gap G`` asks every gap under them to stay above G [m].  Measured: with seeds 11 to 16 and no gap
the search ends at the same law as without, which still collides on the unseen random-pulse leader of
``bench/unseen_leaders.py`` (seed 2027, 10 trials: 176 collisions) and on stop-and-go (17); its smallest gap under
seeds 11 to 20 was 0.28 m (seed 12).

Prints both stages' best and the ``perf_guide`` flags that build the law as a network (``--init-gains`` and
``--init-ridge``); ``--out`` writes them with every stage's numbers as JSON.  On the 2-core machine about 0.065 s a
law (2 trials).

    python bench/ridge_search.py --draws 1500 --draw-seed 5 --local 250 --local-seed 7 \
        --out bench/results/ridge_search.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import dataclasses  # noqa: E402

from bench_controllers import RandomPulseProfile  # noqa: E402

from platoon.controllers.base import ControllerSource, FeedbackController  # noqa: E402
from platoon.metrics import evaluate_rollout  # noqa: E402
from platoon.scenarios import get_scenario  # noqa: E402
from platoon.simulator import simulate  # noqa: E402
from trainer.model.soft_core_init import ridge_core  # noqa: E402

RANGES = ((0.8, 2.2), (6.0, 11.0), (-math.pi / 2, math.pi / 2), (0.0, 6.0), (0.02, 0.4))
"""The random stage's uniform ranges of (k_p, k_v, t [rad], C, D [m/s^2])."""
LOCAL_STEP = np.array([0.1, 0.4, 0.03, 0.3, 0.02])
"""The local stage's Gaussian step per parameter."""


class RidgeLaw(FeedbackController):
    """The family of the module doc at ``p = (k_p, k_v, t, C, D)``."""

    def __init__(self, p: np.ndarray):
        super().__init__()
        self.p = np.asarray(p, dtype=np.float64)
        self.name = "ridge:" + ",".join(f"{v:.6g}" for v in self.p)

    def accel(self, x: np.ndarray) -> np.ndarray:
        kp, kv, t, c, d = self.p
        return np.clip(ridge_core(x, (kp, kv), (math.cos(t), math.sin(t)), d, c), -5.0, 5.0)

    @property
    def source(self) -> ControllerSource:
        return ControllerSource(spec=self.name, description="ridge-core law (bench only)")


def core_gains(p: np.ndarray) -> tuple[float, float]:
    """The small-signal gains ``(k_p - C cos t, k_v - C sin t)``."""
    return float(p[0] - p[3] * math.cos(p[2])), float(p[1] - p[3] * math.sin(p[2]))


def run(p: np.ndarray, trials: int, seed: int) -> dict:
    m = evaluate_rollout(simulate(get_scenario("paper-100"), RidgeLaw(p), trials, seed))
    return {"p": [float(v) for v in p], "rmse": m.rmse_spacing_mean, "jerk": m.rms_jerk_mean,
            "collisions": m.collisions}


def guarded(p: np.ndarray, leader_seeds: list[int], seed: int, min_gap: float = 0.0) -> bool:
    """Every gap above ``min_gap`` [m] (and no collision) under every random-pulse leader of ``leader_seeds``
    (paper-100's fleet and noise, 2 trials)."""
    base = get_scenario("paper-100")
    for s in leader_seeds:
        scen = dataclasses.replace(base, name="random-pulses", profile=RandomPulseProfile(s))
        m = evaluate_rollout(simulate(scen, RidgeLaw(p), 2, seed))
        if m.collisions or not m.min_gap > min_gap:
            return False
    return True


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python bench/ridge_search.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--draws", type=int, default=1500)
    ap.add_argument("--draw-seed", type=int, default=5)
    ap.add_argument("--jerk-budget", type=float, default=7.0, help="the random stage's budget [m/s^3]")
    ap.add_argument("--local", type=int, default=250)
    ap.add_argument("--local-seed", type=int, default=7)
    ap.add_argument("--local-budget", type=float, default=6.85, help="the local stage's budget [m/s^3]")
    ap.add_argument("--core-kp", type=float, nargs=2, default=(0.005, 0.1), metavar=("LO", "HI"))
    ap.add_argument("--seed", type=int, default=1, help="the simulator's noise seed (evaluate uses 0)")
    ap.add_argument("--guard-leader-seeds", type=int, nargs="*", default=[], metavar="S",
                    help="random-pulse leaders every kept law must survive without collision (none: no guard)")
    ap.add_argument("--guard-min-gap", type=float, default=0.0, metavar="G",
                    help="with --guard-leader-seeds: every gap under them above G [m] (default 0)")
    ap.add_argument("--kp-range", type=float, nargs=2, default=RANGES[0], metavar=("LO", "HI"),
                    help="the random stage's large-signal k_p range (default %(default)s)")
    ap.add_argument("--kv-range", type=float, nargs=2, default=RANGES[1], metavar=("LO", "HI"),
                    help="the random stage's large-signal k_v range (default %(default)s)")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    ranges = (tuple(args.kp_range), tuple(args.kv_range)) + RANGES[2:]
    lo, hi = args.core_kp
    if not 0.0 < lo <= hi or args.draws < 1 or args.local < 0:
        ap.error("--core-kp needs 0 < LO <= HI, --draws >= 1 and --local >= 0")
    started = time.perf_counter()
    rng = np.random.default_rng(args.draw_seed)
    drawn = []
    for _ in range(args.draws):
        while True:
            p = np.array([rng.uniform(a, b) for a, b in ranges])
            kp, kv = core_gains(p)
            if lo <= kp <= hi and kv >= 2.0:
                break
        drawn.append(run(p, 2, args.seed))
    ok = sorted((r for r in drawn if r["collisions"] == 0 and r["jerk"] <= args.jerk_budget), key=lambda r: r["rmse"])
    first = next((r for r in ok if guarded(np.asarray(r["p"]), args.guard_leader_seeds, args.seed,
                                                 args.guard_min_gap)), None)
    if first is None:
        print(f"no collision-free law within {args.jerk_budget:g} m/s^3 among {args.draws} draws")
        return 1
    print(f"random stage: {args.draws} laws, best {first['rmse']:.4f} m at {first['jerk']:.3f} m/s^3: "
          f"{np.round(first['p'], 4).tolist()} ({time.perf_counter() - started:.0f} s)")
    rng = np.random.default_rng(args.local_seed)
    best_p = np.asarray(first["p"])
    best = run(best_p, 4, args.seed)
    kept = best["collisions"] == 0 and best["jerk"] <= args.local_budget  # the first stage's law passed the guard
    best = best if kept else {**best, "rmse": math.inf}
    for _ in range(args.local):
        c = best_p + rng.normal(size=5) * LOCAL_STEP
        if not lo <= core_gains(c)[0] <= hi or c[4] <= 0.005 or c[3] < 0.0:
            continue
        r = run(c, 4, args.seed)
        if (r["collisions"] == 0 and r["jerk"] <= args.local_budget and r["rmse"] < best["rmse"]
                and guarded(c, args.guard_leader_seeds, args.seed, args.guard_min_gap)):
            best, best_p = r, c
    if not math.isfinite(best["rmse"]):
        print(f"the local stage found no law within {args.local_budget:g} m/s^3")
        return 1
    kp, kv, t, c, d = best_p
    flags = (f"--init-gains {kp:.6g} {kv:.6g} --init-ridge {math.cos(t):.6g} {math.sin(t):.6g} {d:.6g} {c:.6g}")
    print(f"local stage: best {best['rmse']:.4f} m at {best['jerk']:.3f} m/s^3 (4 trials, seed {args.seed}): "
          f"{np.round(best_p, 4).tolist()}, small-signal gains {np.round(core_gains(best_p), 4).tolist()} "
          f"({time.perf_counter() - started:.0f} s)")
    print("the law as a network: python -m trainer.perf_guide " + flags + " --steps 1 --lr 0 --out FILE")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"command": "python bench/ridge_search.py " + " ".join(
            sys.argv[1:] if argv is None else argv), "random": first, "local": best, "perf_guide_flags": flags,
            "core_gains": core_gains(best_p), "wall_s": time.perf_counter() - started}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
