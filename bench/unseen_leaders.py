"""Are the unseen leaders of ``bench/bench_controllers.py`` feasible for a static law at all? (issue 31)

Runs controllers (``python -m platoon evaluate``'s specs: ``linear:K1,K2[,UMAX]``, ``neural:FILE``, ``dmpc``)
on the two leaders no controller was trained on, ``random-pulses`` (the guide loss's random leader with its
own seed) and ``stop-and-go`` (20 -> 8 -> 24 -> 15 m/s at 2 m/s^2), exactly as ``bench_controllers.py``
builds them (100 vehicles, d = 5 m, paper-100's fleet and noise, 60 s), with the same simulator and metrics,
and writes one Markdown table (collisions: colliding (trial, vehicle) pairs; min gap [m]; mean spacing RMSE
[m]; RMS jerk [m/s^3]) and the raw numbers as JSON.

    python bench/unseen_leaders.py linear:0.3,6,5 linear:1.2,8,5 neural:checkpoints/learned_n1.json --out DIR
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench_controllers import RandomPulseProfile  # noqa: E402

from platoon.controllers.registry import build_controllers  # noqa: E402
from platoon.evaluate import run_study  # noqa: E402
from platoon.profiles import RampProfile  # noqa: E402
from platoon.scenarios import Scenario, get_scenario  # noqa: E402

log = logging.getLogger("unseen_leaders")


def unseen(leader_seed: int) -> dict[str, Scenario]:
    """The two unseen leaders of ``bench_controllers.py`` (same construction, same names)."""
    base = get_scenario("paper-100")
    return {
        f"random-pulses (seed {leader_seed})": dataclasses.replace(
            base, name="random-pulses", description="unseen random-pulse leader",
            profile=RandomPulseProfile(leader_seed)),
        "stop-and-go": dataclasses.replace(
            base, name="stop-and-go", description="20 -> 8 -> 24 -> 15 m/s at 2 m/s^2",
            profile=RampProfile(v0=20.0, waypoints=((5.0, 8.0, 2.0), (20.0, 24.0, 2.0), (40.0, 15.0, 2.0)))),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("specs", nargs="+", help="controller specs, as python -m platoon evaluate takes them")
    p.add_argument("--out", type=Path, required=True, help="folder for table.md and results.json")
    p.add_argument("--trials", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--leader-seed", type=int, default=2027)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    args.out.mkdir(parents=True, exist_ok=True)
    lines = ["| leader | controller | collisions | min gap [m] | spacing RMSE [m] | RMS jerk [m/s^3] |",
             "|---|---|---|---|---|---|"]
    raw: dict[str, dict[str, dict]] = {}
    for title, scenario in unseen(args.leader_seed).items():
        t0 = time.perf_counter()
        result = run_study(scenario, build_controllers(args.specs), trials=args.trials, seed=args.seed)
        raw[title] = {}
        for spec, (_, metrics) in zip(args.specs, result.metrics.items(), strict=True):
            m = metrics.to_json()
            raw[title][spec] = {k: m[k] for k in ("collisions", "min_gap", "rmse_spacing_mean", "rms_jerk_mean")}
            lines.append(f"| {title} | {spec} | {m['collisions']} | {m['min_gap']:.3g} | "
                         f"{m['rmse_spacing_mean']:.3g} | {m['rms_jerk_mean']:.3g} |")
        log.info("%s: %.1f s", title, time.perf_counter() - t0)
    (args.out / "table.md").write_text("\n".join(lines) + "\n")
    (args.out / "results.json").write_text(json.dumps(raw, indent=1) + "\n")
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
