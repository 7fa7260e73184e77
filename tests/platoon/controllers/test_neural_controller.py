"""platoon.controllers.neural: a certificate's network equal to k^T x reproduces the linear controller."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from platoon.controllers.linear import PAPER_GAINS, LinearFeedback
from platoon.controllers.neural import NeuralController, linear_feedback_network
from platoon.scenarios import get_scenario
from platoon.simulator import simulate
from verifier.compiled.problem import CompiledNetwork
from verifier.model.certificate_io import CertificateError


@pytest.mark.parametrize("slope", [0.0, 0.1, 0.5])
def test_network_is_exactly_linear(slope: float) -> None:
    X = np.random.default_rng(0).normal(0, 10, (200, 2))
    U = CompiledNetwork.from_model(linear_feedback_network(PAPER_GAINS, negative_slope=slope))(X)[:, 0]
    np.testing.assert_allclose(U, X @ np.array(PAPER_GAINS), rtol=1e-13, atol=1e-12)


def test_clamp_is_applied() -> None:
    ctrl = NeuralController(linear_feedback_network(PAPER_GAINS, bound=3.0))
    x = np.array([[[10.0, 0.0], [0.5, 0.25], [-10.0, -1.0]]])
    np.testing.assert_allclose(ctrl.accel(x), [[3.0, 1.0, -3.0]])


def test_matches_linear_trajectories(linear_certificate: Path) -> None:
    scen = get_scenario("sinusoid").with_overrides(vehicles=8, duration=8.0)
    lin = simulate(scen, LinearFeedback(), trials=2, seed=3)
    neu = simulate(scen, NeuralController.from_certificate(linear_certificate), trials=2, seed=3)
    np.testing.assert_allclose(neu.p, lin.p, rtol=0, atol=1e-9)
    np.testing.assert_allclose(neu.u, lin.u, rtol=0, atol=1e-9)


def test_bad_certificates_raise_certificate_error(tmp_path: Path, linear_certificate: Path) -> None:
    with pytest.raises(CertificateError, match="cannot read"):
        NeuralController.from_certificate(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(CertificateError, match="not valid JSON"):
        NeuralController.from_certificate(tmp_path / "bad.json")
    doc = json.loads(linear_certificate.read_text())
    doc["system"] = {"kind": "linear", "A": [[1.0, 0.1], [0.0, 1.0]], "B": [[0.0], [0.1]]}
    (tmp_path / "linear_system.json").write_text(json.dumps(doc))
    with pytest.raises(CertificateError, match="not a platoon"):
        NeuralController.from_certificate(tmp_path / "linear_system.json")


def test_dt_mismatch_is_logged(linear_certificate: Path, caplog: pytest.LogCaptureFixture) -> None:
    scen = get_scenario("sinusoid").with_overrides(vehicles=2, duration=1.0)
    import dataclasses

    scen = dataclasses.replace(scen, dt=0.05)
    simulate(scen, NeuralController.from_certificate(linear_certificate), trials=1)
    assert "dt = 0.1" in caplog.text
