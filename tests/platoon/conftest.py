"""Shared fixtures for the platoon tests: a certificate whose controller is exactly u = k^T x."""

from __future__ import annotations

from pathlib import Path

import pytest

from platoon.controllers.linear import PAPER_GAINS
from platoon.controllers.neural import linear_feedback_network
from verifier.model.certificate import Certificate, Layer, Network, PlatoonSystem, Region
from verifier.model.certificate_io import certificate_to_json


def write_linear_certificate(path: Path, bound: float | None = 1e6, negative_slope: float = 0.1,
                             vehicles: int = 1, box: list[float] | None = None,
                             metadata: dict[str, object] | None = None) -> Path:
    """A lyapcert/v1 file whose controller reproduces the paper's linear feedback inside its clamp.

    ``box``: the region's upper corner (2 N values; the lower is its negative), default all 1.
    (The Lyapunov network is a placeholder: these files are for simulation, not for the verifier.)
    """
    upper = [1.0] * (2 * vehicles) if box is None else box
    cert = Certificate(
        system=PlatoonSystem(kind="platoon", vehicles=vehicles, dt=0.1),
        lyapunov=Network(layers=[Layer(weight=[[1.0, 0.5] * vehicles, [-1.0, -0.5] * vehicles]),
                                 Layer(weight=[[1.0, 1.0]])]),
        controller=linear_feedback_network(PAPER_GAINS, negative_slope=negative_slope, bound=bound),
        region=Region(lower=[-u for u in upper], upper=upper),
        eps1=0.01,
        eps2=0.01,
        metadata=metadata,
    )
    path.write_text(certificate_to_json(cert))
    return path


@pytest.fixture
def linear_certificate(tmp_path: Path) -> Path:
    return write_linear_certificate(tmp_path / "linear.json")
