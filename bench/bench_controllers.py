"""The controller comparison of BENCHMARKS.md: every controller on the four named scenarios (through
``python -m platoon evaluate``) and on leader profiles that are not in the repository.

Named scenarios: ``paper-100``, ``hardware-5``, ``braking``, ``sinusoid``, each run as
``python -m platoon evaluate --controllers ... --scenario S --trials T --seed SEED --no-plots``; the table is
read back from each ``results.json``.  Unseen leaders (simulated in-process with the same simulator and
metrics, 100 vehicles, d = 5 m, tau ~ U[0.2, 0.8] s, paper-100's noise, 60 s):

* ``random-pulses``: the guide loss's random leader (``trainer.learning.guide.leader_velocities``: acceleration
  pulses and one braking) drawn with ``--leader-seed`` (training draws from the run's own seed stream);
* ``stop-and-go``: 20 -> 8 -> 24 -> 15 m/s with 2 m/s^2 ramps.

Controllers: ``dmpc``, ``linear`` (k = (1, 2)), linear k = (1.2, 8) clamped to +-5 m/s^2 (written as an
exact network, ``platoon.controllers.neural.linear_feedback_network``), and every certificate given.

    python bench/bench_controllers.py controllers/paper100.json checkpoints/perf_n*.json --out /tmp/bench_ctl
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from platoon.controllers.neural import linear_feedback_network  # noqa: E402
from platoon.controllers.registry import build_controllers  # noqa: E402
from platoon.evaluate import run_study  # noqa: E402
from platoon.profiles import RampProfile  # noqa: E402
from platoon.scenarios import get_scenario  # noqa: E402
from trainer.learning.guide import GuideConfig, leader_velocities  # noqa: E402
from verifier.model.certificate import Certificate, Network, PlatoonSystem, Region  # noqa: E402
from verifier.model.certificate_io import certificate_to_json  # noqa: E402

log = logging.getLogger("bench_controllers")

SCENARIOS = ("paper-100", "hardware-5", "braking", "sinusoid")
COLUMNS = ("collisions", "min gap [m]", "spacing RMSE [m]", "last vehicle [m]", "velocity RMSE [m/s]",
           "RMS jerk [m/s^3]")


@dataclass(frozen=True)
class RandomPulseProfile:
    """The guide loss's random leader with its own seed: speeds ``velocities(dt, steps)`` (steps+1,) [m/s]."""

    seed: int
    v0: float = 20.0

    def velocities(self, dt: float, steps: int) -> np.ndarray:
        cfg = GuideConfig(duration=steps * dt, v0=self.v0, brake_probability=1.0)
        return leader_velocities(cfg, dt, np.random.default_rng(self.seed), episodes=1)[0]


def linear_certificate(path: Path, gains: tuple[float, float], bound: float) -> Path:
    """A lyapcert/v1 document whose controller is exactly ``clamp(k^T x, +-bound)`` (V: a placeholder
    ``|x|``-free identity network; the document is only read for its controller, never verified)."""
    V = Network(activation={"kind": "leaky_relu", "negative_slope": 0.1},
                layers=[{"weight": [[1.0, 0.0], [0.0, 1.0]]}, {"weight": [[1.0, 1.0]]}])
    cert = Certificate(
        system=PlatoonSystem(kind="platoon", vehicles=1, dt=0.1), lyapunov=V,
        controller=linear_feedback_network(gains, bound=bound),
        region=Region(lower=[-0.1, -0.1], upper=[0.1, 0.1]), eps1=0.01, eps2=0.01,
        metadata={"verified": False, "note": f"linear k = {gains}, clamp +-{bound}: a simulation baseline"},
    )
    path.write_text(certificate_to_json(cert) + "\n")
    return path


def row(name: str, m: dict) -> list[str]:
    return [name, str(m["collisions"]), f"{m['min_gap']:.3g}", f"{m['rmse_spacing_mean']:.3g}",
            f"{m['rmse_spacing'][-1]:.3g}", f"{m['rmse_velocity_mean']:.3g}", f"{m['rms_jerk_mean']:.3g}"]


def metrics_json(metrics) -> dict:  # noqa: ANN001 - platoon.metrics.Metrics
    return metrics.to_json()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("certificates", nargs="*", type=Path, help="lyapcert/v1 files whose controllers to compare")
    p.add_argument("--out", type=Path, required=True, help="work folder (results.json per scenario)")
    p.add_argument("--trials", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--leader-seed", type=int, default=2027, help="seed of the unseen random-pulse leader")
    p.add_argument("--no-dmpc", action="store_true", help="leave DMPC out (it is the slowest)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    args.out.mkdir(parents=True, exist_ok=True)
    lin = linear_certificate(args.out / "linear_1.2_8_clamp5.json", (1.2, 8.0), 5.0)
    names = {str(lin): "linear k = (1.2, 8), +-5"}
    names.update({str(c): c.stem for c in args.certificates})
    specs = (["linear"] if args.no_dmpc else ["dmpc", "linear"]) + [f"neural:{c}" for c in [lin, *args.certificates]]
    label = {"dmpc": "DMPC", "linear": "linear k = (1, 2)"}
    lines = ["| scenario | controller | " + " | ".join(COLUMNS) + " |", "|---" * (2 + len(COLUMNS)) + "|"]
    for scen in SCENARIOS:
        out = args.out / scen
        cmd = [sys.executable, "-m", "platoon", "evaluate", "--controllers", ",".join(specs), "--scenario", scen,
               "--trials", str(args.trials), "--seed", str(args.seed), "--out", str(out), "--no-plots",
               "--no-progress"]
        log.info("%s", " ".join(cmd))
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        results = json.loads((out / "results.json").read_text())["controllers"]
        for ctrl, m in results.items():
            spec = m.get("source", {}).get("spec", ctrl)
            name = label.get(spec) or names.get(spec.removeprefix("neural:"), ctrl)
            lines.append(f"| {scen} | " + " | ".join(row(name, m)) + " |")
    base = get_scenario("paper-100")
    unseen = {
        f"random-pulses (seed {args.leader_seed})": dataclasses.replace(
            base, name="random-pulses", description="unseen random-pulse leader",
            profile=RandomPulseProfile(args.leader_seed)),
        "stop-and-go": dataclasses.replace(
            base, name="stop-and-go", description="20 -> 8 -> 24 -> 15 m/s at 2 m/s^2",
            profile=RampProfile(v0=20.0, waypoints=((5.0, 8.0, 2.0), (20.0, 24.0, 2.0), (40.0, 15.0, 2.0)))),
    }
    for title, scenario in unseen.items():
        controllers = build_controllers(specs)
        result = run_study(scenario, controllers, trials=args.trials, seed=args.seed)
        for spec, (ctrl, metrics) in zip(specs, result.metrics.items(), strict=True):
            name = label.get(spec) or names.get(spec.removeprefix("neural:"), ctrl)
            lines.append(f"| {title} | " + " | ".join(row(name, metrics_json(metrics))) + " |")
        log.info("%s done", title)
    text = "\n".join(lines) + "\n"
    (args.out / "table.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
