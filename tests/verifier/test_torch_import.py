"""``from verifier import from_torch`` (issue 33 item 3): torch networks in, the same functions out."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch
from pydantic import ValidationError
from torch import nn

from verifier import from_torch
from verifier.compiled.problem import Problem
from verifier.model.certificate_build import ConversionError, OffsetError

A = [[1.0, 0.1], [0.981, 1.0]]
B = [[0.0], [0.1]]
BOX = ([-0.5, -0.5], [0.5, 0.5])


def nets(seed: int = 0, slope: float = 0.0) -> tuple[nn.Sequential, nn.Sequential]:
    """A random 2-16-1 controller with biases and a Hardtanh clamp at +-20, and a bias-free 2-16-16-1 V."""
    torch.manual_seed(seed)
    act = (lambda: nn.LeakyReLU(slope)) if slope else nn.ReLU
    pi = nn.Sequential(nn.Linear(2, 16), act(), nn.Linear(16, 1), nn.Hardtanh(-20.0, 20.0))
    V = nn.Sequential(nn.Linear(2, 16, bias=False), act(), nn.Linear(16, 16, bias=False), act(),
                      nn.Linear(16, 1, bias=False))
    return V.double(), pi.double()


@pytest.mark.parametrize("slope", [0.0, 0.2])
def test_the_certificate_computes_the_torch_networks(slope):
    """Sampled points: V equal to torch's, pi equal to torch's minus its offset (the fold), both clamped."""
    V, pi = nets(1, slope)
    cert = from_torch(V, pi, (A, B), BOX, 0.01, 0.01, fold_offset=True)
    assert cert.controller.activation.slope == slope and cert.lyapunov.activation.slope == slope
    p = Problem.from_certificate(cert)
    X = np.random.default_rng(0).uniform(-0.5, 0.5, size=(500, 2))
    with torch.no_grad():
        t = torch.tensor(X)
        v_torch = V(t)[:, 0].numpy()
        raw = pi[:3](t) - pi[:3](torch.zeros(1, 2, dtype=torch.float64))
        u_torch = torch.clamp(raw, -20.0, 20.0).numpy()
    np.testing.assert_allclose(p.V(X), v_torch, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(p.u(X), u_torch, rtol=1e-10, atol=1e-12)
    assert p.u(np.zeros(2))[0, 0] == 0.0


def test_an_offset_is_refused_in_one_line_without_the_fold():
    V, pi = nets()
    with pytest.raises(OffsetError) as info:
        from_torch(V, pi, (A, B), BOX, 0.01, 0.01)
    text = str(info.value)
    assert "\n" not in text and text.startswith("the origin is not an equilibrium of the closed loop: pi(0) = ")
    assert "fold_offset=True" in text


def test_explicit_output_bounds_and_a_platoon():
    torch.manual_seed(3)
    V = nn.Sequential(nn.Linear(4, 8, bias=False), nn.ReLU(), nn.Linear(8, 1, bias=False))
    pi = nn.Sequential(nn.Linear(2, 8, bias=False), nn.ReLU(), nn.Linear(8, 1, bias=False))
    cert = from_torch(V, pi, {"kind": "platoon", "vehicles": 2, "dt": 0.1}, ([-1.0] * 4, [1.0] * 4), 0.01, 0.01,
                      output_bounds=(-3.0, 3.0))
    assert cert.system.kind == "platoon" and cert.controller.output_bounds.upper == [3.0]
    with pytest.raises(ConversionError, match="output bounds were given too"):
        from_torch(*nets(), (A, B), BOX, 0.01, 0.01, output_bounds=(-1.0, 1.0), fold_offset=True)


@pytest.mark.parametrize(("controller", "needle"), [
    (nn.Sequential(nn.Linear(2, 4), nn.Tanh(), nn.Linear(4, 1)),
     "controller[1] (Tanh): unsupported module; supported: Linear, ReLU, LeakyReLU, and Hardtanh as the last module"),
    (nn.Sequential(nn.Linear(2, 4), nn.ReLU(), nn.Dropout(0.1), nn.Linear(4, 1)), "controller[2] (Dropout)"),
    (nn.Sequential(nn.Linear(2, 4), nn.ReLU(), nn.Linear(4, 4), nn.LeakyReLU(0.1), nn.Linear(4, 1)),
     "controller[3] (LeakyReLU): slopes [0.0, 0.1] in one network"),
    (nn.Sequential(nn.Linear(2, 4), nn.ReLU()), "controller[1] (ReLU): ends with an activation"),
    (nn.Sequential(nn.Linear(2, 4), nn.Hardtanh(), nn.Linear(4, 1)), "controller[1] (Hardtanh): a clamp is"),
    (nn.Linear(2, 1), "controller: expected a torch.nn.Sequential, got Linear"),
])
def test_unsupported_modules_are_named(controller, needle):
    V, _ = nets()
    with pytest.raises(ConversionError) as info:
        from_torch(V, controller, (A, B), BOX, 0.01, 0.01)
    assert needle in str(info.value) and "\n" not in str(info.value)


def test_a_clamp_on_v_is_refused_and_wrong_shapes_name_the_field():
    V, pi = nets()
    with pytest.raises(ConversionError, match=r"lyapunov\[5\] \(Hardtanh\)"):
        from_torch(nn.Sequential(*V, nn.Hardtanh()), pi, (A, B), BOX, 0.01, 0.01, fold_offset=True)
    wide = nn.Sequential(nn.Linear(2, 4), nn.ReLU(), nn.Linear(4, 2))
    with pytest.raises(ValidationError, match=r"system.B has 1 column"):
        from_torch(V, wide, (A, B), BOX, 0.01, 0.01, fold_offset=True)


def test_importing_the_verifier_loads_no_torch():
    code = ("import sys, verifier, verifier.model.torch_import, verifier.model.certificate_io; "
            "assert 'torch' not in sys.modules and 'onnx' not in sys.modules, 'loaded'")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
