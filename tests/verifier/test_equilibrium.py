"""The origin must be an equilibrium: ``f(0) != 0`` is refused in one line before any MILP (issue 33 item 1)."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from api.settings import Settings
from api.web.errors import ApiError
from api.web.schemas import parse_verify_body
from verifier.compiled.equilibrium import EQUILIBRIUM_RTOL, equilibrium_error, origin_offset
from verifier.model.certificate import Certificate
from verifier.model.certificate_io import CertificateError, parse_certificate

ROOT = Path(__file__).resolve().parents[2]
PENDULUM = {"kind": "linear", "A": [[1.0, 0.1], [0.981, 1.0]], "B": [[0.0], [0.1]]}


def pendulum(offset: float = 0.05, clamp: tuple[float, float] = (-20.0, 20.0)) -> dict[str, Any]:
    """The issue's pendulum with a linear controller u = -K x + offset and V(x) = |x_1| + |x_2|."""
    return {
        "system": copy.deepcopy(PENDULUM),
        "lyapunov": {"activation": {"kind": "relu"},
                     "layers": [{"weight": [[1, 0], [-1, 0], [0, 1], [0, -1]]}, {"weight": [[1, 1, 1, 1]]}]},
        "controller": {"layers": [{"weight": [[-15.0, -6.0]], "bias": [offset]}],
                       "output_bounds": {"lower": [clamp[0]], "upper": [clamp[1]]}},
        "region": {"lower": [-0.5, -0.5], "upper": [0.5, 0.5]},
        "eps1": 0.01,
        "eps2": 0.01,
    }


def test_the_message_names_pi0_and_f0_in_one_line():
    with pytest.raises(CertificateError) as info:
        parse_certificate(pendulum(0.05))
    ((field, message),) = info.value.errors
    assert field == "controller" and "\n" not in message
    assert message.startswith("the origin is not an equilibrium of the closed loop: pi(0) = 0.05 (f(0) = (0, 0.005))")


def test_f0_is_b_times_the_clamped_output():
    """The clamp acts first: a clamp [0.1, 1] makes pi(0) = 0.1 from a zero network; B's zero column hides any
    offset (pi(0) != 0 but f(0) = 0: the origin is an equilibrium)."""
    doc = pendulum(0.0, clamp=(0.1, 1.0))
    off = origin_offset(Certificate.model_validate(doc))
    np.testing.assert_allclose(off.u0, [0.1])
    np.testing.assert_allclose(off.f0, [0.0, 0.01])
    doc = pendulum(0.3)
    doc["system"]["B"] = [[0.0], [0.0]]
    assert equilibrium_error(Certificate.model_validate(doc)) is None


def test_the_tolerance_is_relative_to_the_box():
    """Rounding-sized offsets pass; the same offset relative to a tiny box does not."""
    assert equilibrium_error(Certificate.model_validate(pendulum(1e-17))) is None
    doc = pendulum(1e-6)
    assert equilibrium_error(Certificate.model_validate(doc)) is not None  # f(0) = 1e-7, box 0.5
    doc["region"] = {"lower": [-1e6, -1e6], "upper": [1e6, 1e6]}  # radius 1e6: tol 1e-6 > 1e-7
    assert EQUILIBRIUM_RTOL * 1e6 > 1e-7
    assert equilibrium_error(Certificate.model_validate(doc)) is None


def test_a_platoon_with_an_offset_is_refused_and_a_folded_one_passes():
    doc = pendulum(0.05)
    doc["system"] = {"kind": "platoon", "vehicles": 3, "dt": 0.1}
    doc["controller"]["layers"][0]["weight"] = [[-1.0, -2.0]]
    doc["lyapunov"]["layers"] = [{"weight": np.kron(np.eye(6), [[1.0], [-1.0]]).tolist()}, {"weight": [[1.0] * 12]}]
    doc["region"] = {"lower": [-0.5] * 6, "upper": [0.5] * 6}
    with pytest.raises(CertificateError, match=r"pi\(0\) = 0.05 \(f\(0\) = \(0, -0.005, 0, 0, 0, 0\)\)"):
        parse_certificate(doc)
    doc["controller"]["layers"][0]["bias"] = [0.0]
    assert parse_certificate(doc).system.kind == "platoon"


def test_the_committed_certificates_are_equilibria():
    for path in sorted((ROOT / "checkpoints").glob("*.json")):
        cert = Certificate.model_validate_json(path.read_text())
        assert equilibrium_error(cert) is None, path.name


def test_the_service_answers_422_naming_the_controller():
    with pytest.raises(ApiError) as info:
        parse_verify_body(json.dumps(pendulum(0.05)).encode(), Settings())
    assert info.value.status == 422
    assert [f for f, _ in info.value.errors] == ["controller"]
    assert "not an equilibrium" in info.value.errors[0][1]


@pytest.mark.parametrize("command", ["verify", "check"])
def test_the_cli_exits_2_with_one_line_before_any_milp(tmp_path, command):
    path = tmp_path / "offset.json"
    path.write_text(json.dumps(pendulum(0.05)))
    out = subprocess.run([sys.executable, "-m", "verifier", command, str(path), "--quiet"], capture_output=True,
                         text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 2, out.stderr
    lines = [line for line in out.stderr.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and "the origin is not an equilibrium of the closed loop: pi(0) = 0.05" in lines[0]
    assert "Traceback" not in out.stderr
