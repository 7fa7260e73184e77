"""The paper's study in one call: every controller on one scenario, results.json and the figures."""

from __future__ import annotations

import dataclasses
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from platoon.controllers.base import Controller, ControllerSource
from platoon.metrics import ClaimCoverage, Metrics, claim_coverage, evaluate_rollout
from platoon.pareto import FrontPoint, linear_front, plot_pareto
from platoon.plots import plot_rmse, plot_trajectories, spacing_error_limits
from platoon.scenarios import Scenario
from platoon.simulator import Rollout, simulate
from verifier.compiled.affinity import Affinity

log = logging.getLogger(__name__)

RESULTS_FORMAT = "lyapcert-platoon-results/v1"


@dataclass(frozen=True)
class StudyResult:
    """Per controller (in the order given) its metrics, rollout and source, and for a controller from a
    certificate how much of the run its claim covers; ``forms``: each static law's form (``affine``,
    ``affine, clamped``, ``nonlinear, D m/s^2``), with the certificates' measurements in ``affinity``;
    ``front``: the linear family on the same scenario (``platoon.pareto``; empty when not asked for)."""

    scenario: Scenario
    seed: int
    trials: int
    metrics: dict[str, Metrics]
    rollouts: dict[str, Rollout]
    sources: dict[str, ControllerSource] = field(default_factory=dict)
    coverage: dict[str, ClaimCoverage] = field(default_factory=dict)
    forms: dict[str, str] = field(default_factory=dict)
    affinity: dict[str, Affinity] = field(default_factory=dict)
    front: list[FrontPoint] = field(default_factory=list)


def scenario_json(scenario: Scenario, tau: np.ndarray) -> dict[str, object]:
    """The scenario's parameters and the fleet's tau (N,) [s] as plain JSON."""
    data = dataclasses.asdict(scenario)
    data["profile"] = {"kind": type(scenario.profile).__name__, **dataclasses.asdict(scenario.profile)}
    data["steps"] = scenario.steps
    data["tau"] = [float(x) for x in tau]
    return data


def run_study(
    scenario: Scenario, controllers: list[Controller], trials: int, seed: int = 0, progress: bool = False,
    front: bool = False,
) -> StudyResult:
    """Simulate every controller on the same fleet and noise (``trials`` trials, seeded by ``seed``);
    ``front``: also the linear family of ``platoon.pareto`` (for the Pareto figure).

    A controller with a certificate claim (``claim`` attribute) whose run has another N or leaves the
    certified box gets a warning on the ``platoon.evaluate`` logger.
    """
    metrics: dict[str, Metrics] = {}
    rollouts: dict[str, Rollout] = {}
    sources: dict[str, ControllerSource] = {}
    coverage: dict[str, ClaimCoverage] = {}
    forms: dict[str, str] = {}
    affinity: dict[str, Affinity] = {}
    for ctrl in controllers:
        rollout = simulate(scenario, ctrl, trials=trials, seed=seed, progress=progress)
        rollouts[ctrl.name] = rollout
        metrics[ctrl.name] = evaluate_rollout(rollout)
        sources[ctrl.name] = getattr(ctrl, "source", None) or ControllerSource(
            spec=ctrl.name, description=f"a {type(ctrl).__name__} given in Python")
        claim = getattr(ctrl, "claim", None)
        if claim is not None:
            coverage[ctrl.name] = claim_coverage(rollout, claim)
            warning = coverage[ctrl.name].warning(ctrl.name, scenario.vehicles)
            if warning:
                log.warning("%s", warning)
        if getattr(ctrl, "form", None):
            forms[ctrl.name] = ctrl.form
        if getattr(ctrl, "affinity", None) is not None:
            affinity[ctrl.name] = ctrl.affinity
        extra = _solver_json(ctrl)
        if extra:
            log.info("%s solver: %s", ctrl.name, extra)
    points = linear_front(scenario, trials, seed) if front else []
    return StudyResult(scenario=scenario, seed=seed, trials=trials, metrics=metrics, rollouts=rollouts,
                       sources=sources, coverage=coverage, forms=forms, affinity=affinity, front=points)


def _solver_json(ctrl: Controller) -> dict[str, object]:
    """DMPC's solve counters and step times, empty for the feedback controllers."""
    stats = getattr(ctrl, "stats", None)
    steps = getattr(ctrl, "step_seconds", None)
    if stats is None or not steps:
        return {}
    return {**dataclasses.asdict(stats), "median_step_ms": 1e3 * float(np.median(steps))}


def results_json(
    result: StudyResult, solver: dict[str, dict[str, object]] | None = None
) -> dict[str, object]:
    """The ``results.json`` document (see docs/platoon.md)."""
    any_rollout = next(iter(result.rollouts.values()))
    controllers = {}
    for name, m in result.metrics.items():
        controllers[name] = {}
        if name in result.sources:
            controllers[name]["source"] = result.sources[name].to_json()
        if name in result.coverage:
            controllers[name]["certificate"] = result.coverage[name].to_json()
        if name in result.forms:
            controllers[name]["form"] = result.forms[name]
        if name in result.affinity:
            controllers[name]["affinity"] = result.affinity[name].to_json()
        controllers[name].update(m.to_json())
        if solver and solver.get(name):
            controllers[name]["solver"] = solver[name]
    doc = {
        "format": RESULTS_FORMAT,
        "scenario": scenario_json(result.scenario, any_rollout.tau),
        "seed": result.seed,
        "trials": result.trials,
        "controllers": controllers,
    }
    if result.front:
        doc["linear_front"] = [p.to_json() for p in result.front]
    return doc


def write_outputs(
    result: StudyResult, out: Path, controllers: list[Controller] | None = None, plots: bool = True
) -> list[Path]:
    """Write ``out/results.json``, ``out/trajectories_<name>.png`` (trial 0), ``out/rmse.png`` and, when the
    study has the linear front, ``out/pareto.png``."""
    out.mkdir(parents=True, exist_ok=True)
    solver = {c.name: _solver_json(c) for c in controllers or []}
    paths = [out / "results.json"]
    paths[0].write_text(json.dumps(results_json(result, solver), indent=1, allow_nan=False) + "\n")
    if plots:
        limits = spacing_error_limits(result.rollouts.values())
        for name, rollout in result.rollouts.items():
            safe = name.replace(":", "_").replace("/", "_").replace(",", "_")
            paths.append(plot_trajectories(rollout, out / f"trajectories_{safe}.png", spacing_limits=limits))
        paths.append(plot_rmse(result.metrics, out / "rmse.png",
                               title=f"{result.scenario.name}: {result.trials} trials, seed {result.seed}"))
        if result.front:
            paths.append(plot_pareto(result.metrics, result.front, out / "pareto.png",
                                     title=f"{result.scenario.name}: {result.trials} trials, seed {result.seed}; "
                                     "below the grey line beats every linear law of the family"))
    return paths
