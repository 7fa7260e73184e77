"""trainer.perf_certify: the loop's verifier answer and its counterexamples, re-evaluated here in float64."""

from __future__ import annotations

import torch

from trainer.model.linear_init import controller_layers, l1_lyapunov, lyapunov_layers
from trainer.model.models import ControllerNet, LyapunovNet
from trainer.perf_certify import CertifyRun, certify
from trainer.perf_guide import PerfTarget
from verifier.compiled.linear import platoon_matrices
from verifier.compiled.problem import CompiledNetwork


def test_counterexamples_violate_decrease_in_float64(monkeypatch) -> None:  # noqa: ANN001 - pytest fixture
    # a short, small paper-100 (monkeypatched get_scenario) keeps the rollouts cheap; the verifier is real
    import trainer.perf_certify as pc
    from platoon.scenarios import get_scenario

    small = get_scenario("paper-100").with_overrides(vehicles=5, duration=6.0)
    monkeypatch.setattr(pc, "get_scenario", lambda name: small)
    torch.manual_seed(0)
    pi = ControllerNet(8, 0.1, True, 5.0)
    pi.set_weights(controller_layers((2.0, 3.0), 8, 0.1))  # string-unstable, clamped on most of the box
    V = LyapunovNet(2, 8, 0.1)
    V.set_weights(lyapunov_layers(l1_lyapunov(1, 0.1, (1.2, 8.0), target=0.985, eps1=0.01).T, 8, 0.1))
    run = CertifyRun(eps2=0.01, samples=64, lyap_steps=1, lyap_weight=0.0)  # L_V off: nothing repairs it
    cert, report, history = certify(pi, V, "paper-100", PerfTarget(), run, rounds=1, steps=1, lr=1e-6)
    assert report is not None and len(history) == 1
    D = run.points(2)
    assert not report.verified and D.shape[1] == 2 and len(D) >= 1
    A, B = platoon_matrices(1, 0.1)
    Vn, pin = CompiledNetwork.from_model(cert.lyapunov), CompiledNetwork.from_model(cert.controller)
    for x in D:
        fx = A @ x + B @ pin(x)[0]
        assert Vn(fx)[0, 0] - (1 - cert.eps2) * Vn(x)[0, 0] > 0.0
