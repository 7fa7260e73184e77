"""The linear front restricted to laws that are safe on the unseen leaders too (issue 31, item 4).

For every clamped linear law ``u = clamp(k_p e_p + k_v e_v, +-UMAX)`` of a grid: ``paper-100`` (spacing RMSE,
RMS jerk, collisions) and the two unseen leaders of ``bench/bench_controllers.py`` (``random-pulses``,
``stop-and-go``, built by ``bench/unseen_leaders.py``: collisions and the minimum gap), the same simulator,
metrics, trials and seed.  Writes every law's numbers (JSON) and, per paper-100 jerk budget, the best law
overall and the best law with no collision on any of the three (Markdown), so a reader sees what safety on
those leaders costs a static law.

    python bench/safe_front.py --kp 0.2 1.6 0.2 --kv 5 11 0.5 --out bench/results/learn31_safe_front.json
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from unseen_leaders import unseen  # noqa: E402

from platoon.controllers.registry import build_controllers  # noqa: E402
from platoon.evaluate import run_study  # noqa: E402
from platoon.scenarios import get_scenario  # noqa: E402

log = logging.getLogger("safe_front")


def grid(spec: list[float]) -> np.ndarray:
    """``[start, stop, step]`` inclusive of ``stop`` (to round-off)."""
    lo, hi, step = spec
    return np.round(np.arange(lo, hi + 0.5 * step, step), 6)


def measure(specs: list[str], trials: int, seed: int, leader_seed: int) -> dict[str, dict]:
    """Per spec: paper-100's rmse, jerk, collisions, min gap and each unseen leader's collisions and min gap."""
    out: dict[str, dict] = {s: {} for s in specs}
    scenarios = {"paper-100": get_scenario("paper-100"), **unseen(leader_seed)}
    for title, scenario in scenarios.items():
        t0 = time.perf_counter()
        result = run_study(scenario, build_controllers(specs), trials=trials, seed=seed)
        for spec, (_, metrics) in zip(specs, result.metrics.items(), strict=True):
            m = metrics.to_json()
            out[spec][title] = {"collisions": int(m["collisions"]), "min_gap": float(m["min_gap"]),
                                "rmse": float(m["rmse_spacing_mean"]), "jerk": float(m["rms_jerk_mean"])}
        log.info("%s: %d laws in %.1f s", title, len(specs), time.perf_counter() - t0)
    return out


def table(results: dict[str, dict], budgets: list[float]) -> str:
    """The module doc's Markdown table."""
    lines = ["| jerk budget [m/s^3] | best law | RMSE [m] | jerk | best law safe on all three | RMSE [m] | jerk |"
             " its min gap: random-pulses, stop-and-go [m] |", "|---|---|---|---|---|---|---|---|"]
    for b in budgets:
        ok = {s: r for s, r in results.items() if r["paper-100"]["jerk"] <= b and r["paper-100"]["collisions"] == 0}
        safe = {s: r for s, r in ok.items() if all(v["collisions"] == 0 for v in r.values())}

        def best(d: dict[str, dict]) -> tuple[str, dict] | None:
            return min(d.items(), key=lambda kv: kv[1]["paper-100"]["rmse"]) if d else None

        cells = [f"{b:g}"]
        for pick in (best(ok), best(safe)):
            if pick is None:
                cells += ["-", "-", "-"]
            else:
                cells += [pick[0], f"{pick[1]['paper-100']['rmse']:.4f}", f"{pick[1]['paper-100']['jerk']:.2f}"]
        bs = best(safe)
        gaps = "-" if bs is None else ", ".join(f"{v['min_gap']:.2f}" for k, v in bs[1].items() if k != "paper-100")
        lines.append("| " + " | ".join([*cells, gaps]) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--kp", type=float, nargs=3, default=(0.2, 1.6, 0.2), metavar=("START", "STOP", "STEP"))
    p.add_argument("--kv", type=float, nargs=3, default=(5.0, 11.0, 0.5), metavar=("START", "STOP", "STEP"))
    p.add_argument("--clamp", type=float, default=5.0)
    p.add_argument("--extra", nargs="*", default=[], help="more controller specs measured alongside")
    p.add_argument("--budgets", type=float, nargs="+", default=[7, 9, 11, 13, 15, 20, 40])
    p.add_argument("--trials", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--leader-seed", type=int, default=2027)
    p.add_argument("--out", type=Path, required=True, help="the JSON file (the table goes to the same stem .md)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    specs = [f"linear:{kp:g},{kv:g},{args.clamp:g}" for kp in grid(args.kp) for kv in grid(args.kv)]
    started = time.perf_counter()
    laws = measure(specs, args.trials, args.seed, args.leader_seed)
    extra = measure(args.extra, args.trials, args.seed, args.leader_seed) if args.extra else {}
    text = table(laws, args.budgets)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"command": "python bench/safe_front.py " + " ".join(
        sys.argv[1:] if argv is None else argv), "wall_seconds": time.perf_counter() - started,
        "laws": laws, "extra": extra}, indent=1) + "\n")
    args.out.with_suffix(".md").write_text(text)
    sys.stdout.write(text)
    for spec, r in extra.items():
        sys.stdout.write(f"{spec}: " + json.dumps(r) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
