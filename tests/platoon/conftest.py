"""Shared fixtures for the platoon tests: a certificate whose controller is exactly u = k^T x."""

from __future__ import annotations

from pathlib import Path

import pytest

from platoon.controllers.linear import PAPER_GAINS
from platoon.controllers.neural import linear_feedback_network
from verifier.certificate import Certificate, Layer, Network, PlatoonSystem, Region, certificate_to_json


def write_linear_certificate(path: Path, bound: float | None = 1e6, negative_slope: float = 0.1) -> Path:
    """A lyapcert/v1 file (N=1) whose controller reproduces the paper's linear feedback inside its clamp."""
    cert = Certificate(
        system=PlatoonSystem(kind="platoon", vehicles=1, dt=0.1),
        lyapunov=Network(layers=[Layer(weight=[[1.0, 0.5], [-1.0, -0.5]]), Layer(weight=[[1.0, 1.0]])]),
        controller=linear_feedback_network(PAPER_GAINS, negative_slope=negative_slope, bound=bound),
        region=Region(lower=[-1.0, -1.0], upper=[1.0, 1.0]),
        eps1=0.01,
        eps2=0.01,
    )
    path.write_text(certificate_to_json(cert))
    return path


@pytest.fixture
def linear_certificate(tmp_path: Path) -> Path:
    return write_linear_certificate(tmp_path / "linear.json")
