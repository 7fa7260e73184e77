"""Shared fixtures for the verifier tests."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from verifier.model.certificate_io import load_certificate
from verifier.options import VerifyOptions
from verifier.results import VerificationReport
from verifier.verify import verify_certificate

DATA = Path(__file__).resolve().parent / "data"
WORST_MODE_TIME_LIMIT_S = 16.0


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


@pytest.fixture(scope="session")
def worst_mode_reference() -> Callable[[str], VerificationReport]:
    """The worst-mode decrease report (attack on, ``WORST_MODE_TIME_LIMIT_S`` s) of a reference case
    ``data/<name>.json``, solved once a session: ``test_attack`` checks it against the Gurobi-proven worst,
    ``test_independent_attack`` against the independent pass and sampling (each solve takes the full limit)."""
    reports: dict[str, VerificationReport] = {}

    def report(name: str) -> VerificationReport:
        if name not in reports:
            cert = load_certificate(DATA / f"{name}.json")
            reports[name] = verify_certificate(cert, VerifyOptions.of(
                conditions=("decrease",), mode="worst", time_limit_s=WORST_MODE_TIME_LIMIT_S))
        return reports[name]

    return report
