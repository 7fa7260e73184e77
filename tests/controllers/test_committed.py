"""The committed controllers do their job in simulation (issue 12's targets, measured here on fewer
trials than BENCHMARKS.md's 10 to keep the suite short), and the paper-style one is never a certificate."""

from __future__ import annotations

from pathlib import Path

import pytest

from platoon.controllers.neural import NeuralController
from platoon.metrics import evaluate_rollout
from platoon.scenarios import get_scenario
from platoon.simulator import simulate
from verifier.model.certificate_io import load_certificate

ROOT = Path(__file__).resolve().parents[2]
PAPER100 = ROOT / "controllers" / "paper100.json"
PERF = sorted(p for p in (ROOT / "checkpoints").glob("perf_n*.json") if p.stem[len("perf_n"):].isdigit())


def _metrics(path: Path, scenario: str, trials: int = 3):
    rollout = simulate(get_scenario(scenario), NeuralController.from_certificate(path), trials=trials, seed=0)
    return evaluate_rollout(rollout)


def test_there_are_performing_certified_checkpoints():
    assert [p.stem for p in PERF] == ["perf_n1", "perf_n2", "perf_n3", "perf_n5"]


@pytest.mark.parametrize("path", PERF, ids=lambda p: p.stem)
@pytest.mark.parametrize("scenario", ["paper-100", "hardware-5"])
def test_certified_checkpoints_are_collision_free_and_comfortable(path, scenario):
    cert = load_certificate(path)
    assert cert.metadata["verified"] is True
    assert cert.metadata["trainer"]["command"].startswith("python -m trainer ")
    m = _metrics(path, scenario)
    assert m.collisions == 0 and m.min_gap > 0
    assert m.rms_jerk_mean <= 15.0


@pytest.mark.parametrize("scenario", ["paper-100", "hardware-5", "braking", "sinusoid"])
def test_paper100_controller_meets_its_targets(scenario):
    m = _metrics(PAPER100, scenario)
    assert m.collisions == 0
    assert m.rms_jerk_mean <= 12.0
    if scenario == "paper-100":
        assert m.rmse_spacing_mean <= 0.45


def test_paper100_is_not_a_certificate_and_stays_out_of_checkpoints():
    cert = load_certificate(PAPER100)
    assert cert.metadata["verified"] is False
    assert cert.metadata["trainer"]["config"]["verify"] is False
    assert cert.system.vehicles == 100
    widths = {len(layer.weight) for layer in cert.controller.layers[:2]}
    assert widths == {32}
    assert not list((ROOT / "checkpoints").rglob("paper100*"))
