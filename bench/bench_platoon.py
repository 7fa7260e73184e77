"""Benchmark of the platoon study (issue 3): the paper's 3 controllers x 10 trials x N = 100.

Measures, on ``paper-100``:
* wall time of ``simulate`` per controller over all trials (median of repeats, min alongside);
* the DMPC's time per step for one trial of N = 100 (100 QPs), with the batched unconstrained screen
  (default) and with every QP sent to DAQP;
* the end-to-end ``python -m platoon evaluate`` command (results.json and figures), once.

The neural controller is the first certificate under ``checkpoints/`` if any, else a certificate built
here whose network is exactly ``u = k^T x`` (k = (1, 2)) clamped to +-3 m/s^2 (the paper's bound).

    python bench/bench_platoon.py --write bench/results/platoon.md
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from platoon.controllers.dmpc import DMPC
from platoon.controllers.linear import PAPER_GAINS, LinearFeedback
from platoon.controllers.neural import NeuralController, linear_feedback_network
from platoon.metrics import evaluate_rollout
from platoon.scenarios import get_scenario
from platoon.simulator import simulate
from verifier.model.certificate import Certificate, Layer, Network, PlatoonSystem, Region
from verifier.model.certificate_io import certificate_to_json

ROOT = Path(__file__).resolve().parents[1]

def neural_certificate(tmp: Path) -> tuple[Path, str]:
    """A certificate path and how it was obtained."""
    found = sorted((ROOT / "checkpoints").glob("*.json"))
    if found:
        return found[0], f"checkpoint `{found[0].relative_to(ROOT)}`"
    cert = Certificate(
        system=PlatoonSystem(kind="platoon", vehicles=1, dt=0.1),
        lyapunov=Network(layers=[Layer(weight=[[1.0, 0.5], [-1.0, -0.5]]), Layer(weight=[[1.0, 1.0]])]),
        controller=linear_feedback_network(PAPER_GAINS, negative_slope=0.1, bound=3.0),
        region=Region(lower=[-1.0, -1.0], upper=[1.0, 1.0]),
        eps1=0.01,
        eps2=0.01,
    )
    path = tmp / "linear_clamped.json"
    path.write_text(certificate_to_json(cert))
    return path, "built certificate: leaky-ReLU network equal to u = k^T x, k = (1, 2), clamp +-3 m/s^2"


def timed_runs(make, scenario, trials: int, repeats: int):  # noqa: ANN001, ANN201
    """``repeats`` timed simulations: (list of wall seconds, the last rollout, the last controller)."""
    walls = []
    for _ in range(repeats):
        ctrl = make()
        t0 = time.perf_counter()
        rollout = simulate(scenario, ctrl, trials=trials, seed=0)
        walls.append(time.perf_counter() - t0)
    return walls, rollout, ctrl


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=5, help="repeats of the cheap controllers")
    parser.add_argument("--dmpc-repeats", type=int, default=3)
    parser.add_argument("--write", type=Path, help="also write the markdown summary here")
    args = parser.parse_args()
    scenario = get_scenario("paper-100")
    lines: list[str] = []
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        cert, cert_note = neural_certificate(tmp)
        rows = []
        for name, make, reps in (
            ("linear", LinearFeedback, args.repeats),
            ("dmpc", DMPC, args.dmpc_repeats),
            ("neural", lambda: NeuralController.from_certificate(cert), args.repeats),
        ):
            walls, rollout, _ = timed_runs(make, scenario, args.trials, reps)
            m = evaluate_rollout(rollout)
            collided = np.nonzero(m.collisions_per_vehicle)[0] + 1
            rows.append((name, statistics.median(walls), min(walls), reps, m.collisions,
                         int(collided.min()) if collided.size else None, m.min_gap,
                         float(m.rmse_spacing[0]), float(m.rmse_spacing[-1])))
        step = {}
        for screen in (True, False):
            ctrl = DMPC(screen=screen)
            simulate(scenario, ctrl, trials=1, seed=0)
            step[screen] = (1e3 * statistics.median(ctrl.step_seconds), ctrl.stats)
        out = tmp / "study"
        command = [sys.executable, "-m", "platoon", "evaluate", "--controllers",
                   f"linear,dmpc,neural:{cert}", "--scenario", "paper-100", "--trials", str(args.trials),
                   "--out", str(out), "--no-progress"]
        t0 = time.perf_counter()
        subprocess.run(command, cwd=ROOT, check=True, capture_output=True)
        cli_wall = time.perf_counter() - t0

    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    lines += [
        "# platoon benchmark (issue 3)",
        "",
        "Command: `python bench/bench_platoon.py --write bench/results/platoon.md`",
        "",
        f"Machine: {os.cpu_count()} cores, {platform.python_implementation()} {platform.python_version()}, "
        f"numpy {np.__version__}; load average at the end {load[0]:.1f} (the CPU is shared, so times are "
        "indicative).",
        f"Scenario `paper-100`: N = {scenario.vehicles}, {scenario.steps} steps of {scenario.dt} s, "
        f"{args.trials} trials, seed 0. Neural: {cert_note}.",
        "",
        "| controller | wall, all trials [s] (median) | min [s] | repeats | collisions (trial, vehicle) "
        "| first colliding vehicle | min gap [m] | spacing RMSE veh 1 / veh N [m] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, med, lo, reps, coll, first, gap, r1, rN in rows:
        lines.append(f"| {name} | {med:.2f} | {lo:.2f} | {reps} | {coll} | {first or '-'} | {gap:.3g} "
                     f"| {r1:.3g} / {rN:.3g} |")
    (ms_s, st_s), (ms_d, st_d) = step[True], step[False]
    lines += [
        "",
        "DMPC time per step, one trial, N = 100 (100 QPs, horizon 50), median over the run's 600 steps:",
        "",
        "| QP path | ms / step | QPs sent to DAQP | seconds inside DAQP |",
        "|---|---|---|---|",
        f"| batched unconstrained screen, DAQP for the rest (default) | {ms_s:.2f} | "
        f"{st_s.daqp_calls} of {st_s.qps} | {st_s.daqp_seconds:.2f} |",
        f"| every QP through DAQP (`DMPC(screen=False)`) | {ms_d:.2f} | {st_d.daqp_calls} of {st_d.qps} | "
        f"{st_d.daqp_seconds:.2f} |",
        "",
        f"End to end, `python -m platoon evaluate --controllers linear,dmpc,neural:CERT --scenario paper-100 "
        f"--trials {args.trials} --out DIR` (3 controllers, results.json and 4 figures): {cli_wall:.1f} s.",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    if args.write:
        args.write.parent.mkdir(parents=True, exist_ok=True)
        args.write.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
