"""A certificate applied outside its claim: sources, the share of states outside the box, N, warnings."""

from __future__ import annotations

import hashlib
import json
import logging
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from platoon.controllers.linear import LinearFeedback
from platoon.controllers.neural import NeuralController
from platoon.evaluate import run_study
from platoon.scenarios import get_scenario
from tests.platoon.conftest import write_linear_certificate

SMALL = ["--vehicles", "3", "--duration", "20", "--no-progress", "--no-plots"]


def _outside_by_loop(x: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """The (trial, step, vehicle) outside flags, one state at a time (vehicle i beyond N_c: box N_c)."""
    trials, steps, N, _ = x.shape
    out = np.zeros((trials, steps, N), dtype=bool)
    for j in range(trials):
        for k in range(steps):
            for i in range(N):
                box = upper[min(i, upper.shape[0] - 1)]
                out[j, k, i] = any(abs(x[j, k, i, c]) > box[c] for c in range(2))
    return out


@pytest.mark.parametrize("vehicles", [1, 3])
def test_outside_share_matches_a_loop(tmp_path: Path, vehicles: int) -> None:
    """A box (0.3 m, 0.4 m/s; vehicle 1: 0.2 m, 0.6 m/s) on hardware-5: the shares equal a plain count."""
    box = [0.2, 0.6] + [0.3, 0.4] * (vehicles - 1)
    cert = write_linear_certificate(tmp_path / "c.json", vehicles=vehicles, box=box)
    scen = get_scenario("hardware-5").with_overrides(vehicles=3, duration=20.0)
    ctrl = NeuralController.from_certificate(cert)
    result = run_study(scen, [ctrl], trials=2, seed=1)
    cov = result.coverage["neural"]
    out = _outside_by_loop(result.rollouts["neural"].errors(), np.reshape(box, (-1, 2)))
    assert 0.0 < out.mean() < 1.0, "the box must cut the run for the test to mean something"
    assert cov.outside_share == pytest.approx(out.mean())
    np.testing.assert_allclose(cov.outside_share_per_vehicle, out.mean(axis=(0, 1)))
    assert cov.outside_any_share == pytest.approx(out.any(axis=-1).mean())
    assert cov.vehicles == vehicles and cov.vehicles_match == (vehicles == 3) and cov.dt_match


def test_covered_run_does_not_warn(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    cert = write_linear_certificate(tmp_path / "c.json", vehicles=3, box=[50.0] * 6)
    scen = get_scenario("hardware-5").with_overrides(vehicles=3, duration=20.0)
    with caplog.at_level(logging.WARNING):
        result = run_study(scen, [NeuralController.from_certificate(cert), LinearFeedback()], trials=2)
    cov = result.coverage["neural"]
    assert cov.outside_share == 0.0 and cov.vehicles_match and cov.warning("neural", 3) is None
    assert set(result.coverage) == {"neural"} and caplog.text == ""


@pytest.mark.slow
def test_results_table_and_warning(tmp_path: Path) -> None:
    """evaluate records each source and the certificate's coverage, shows it and warns on stderr."""
    cert = write_linear_certificate(tmp_path / "n2.json", vehicles=2, box=[0.2, 0.6, 0.3, 0.4],
                                    metadata={"verified": True})
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "platoon", "evaluate", "--controllers", f"linear,neural:{cert}", "--scenario",
         "hardware-5", "--trials", "2", "--out", str(out), *SMALL],
        capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    data = json.loads((out / "results.json").read_text())["controllers"]
    assert data["linear"]["source"]["spec"] == "linear" and "certificate" not in data["linear"]
    src = data["neural"]["source"]
    assert src["spec"] == f"neural:{cert}" and src["path"] == str(cert)
    assert src["sha256"] == hashlib.sha256(cert.read_bytes()).hexdigest()
    claim = data["neural"]["certificate"]
    assert claim["vehicles"] == 2 and claim["vehicles_match"] is False and claim["verified"] is True
    assert 0.0 < claim["outside_region_share"] < 1.0 and len(claim["outside_region_share_per_vehicle"]) == 3
    row = next(line for line in proc.stdout.splitlines() if line.startswith("neural"))
    assert "2 (run 3)" in row and f"{100 * claim['outside_region_share']:.3g}%" in row
    warning = [line for line in proc.stderr.splitlines() if "WARNING" in line]
    assert len(warning) == 1 and "N = 2, the run has N = 3" in warning[0] and "outside its box" in warning[0]


def test_unverified_certificate_is_named_in_the_warning(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    cert = write_linear_certificate(tmp_path / "c.json", vehicles=3, box=[50.0] * 6, metadata={"verified": False})
    scen = get_scenario("hardware-5").with_overrides(vehicles=3, duration=5.0)
    with caplog.at_level(logging.WARNING):
        result = run_study(scen, [NeuralController.from_certificate(cert)], trials=1)
    assert result.coverage["neural"].verified is False and result.coverage["neural"].outside_share == 0.0
    assert "not verified" in caplog.text and "N = " not in caplog.text
