"""The separable form: the modal start, certified decays, the trainer's networks against the verifier's
float64 evaluation, and a short ``--lyapunov-form separable`` run that ends in a verified certificate."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from trainer.cli.main import main
from trainer.config import SeparableConfig, TrainConfig, uniform_box
from trainer.forms.separable_form import SeparableForm
from trainer.forms.separable_writes import PROBE_VEHICLES
from trainer.run.checkpoint import RunInfo
from trainer.separable import build, weights_from_decays
from verifier.compiled.separable_problem import SeparableProblem
from verifier.model.certificate import Certificate
from verifier.model.certificate_io import load_certificate
from verifier.options import VerifyOptions
from verifier.results import Status
from verifier.strategies.compositional.milps import pair_values
from verifier.verify import verify_certificate


def test_weights_follow_the_group_decays():
    c = weights_from_decays(4, {(1,): 0.5, (2,): 0.25, (3, 4): 0.1}, margin=0.0)
    np.testing.assert_allclose(c, [1.0, 0.5, 0.125, 0.0125])


@pytest.mark.slow
def test_modal_start_reproduces_the_measured_decay_on_the_small_box():
    """The lead's modal l1 W and h give q = 0.866 on [-0.3, 0.3]^2 (MILP-proven); bisection agrees."""
    doc, groups = build(5, (1.2, 8.0), 5.0, (1.0, 2.0), (0.01, 1.8), ([-0.3] * 4, [0.3] * 4), 0.005)
    assert groups[(2, 3)] == pytest.approx(0.866, abs=2e-3)
    report = verify_certificate(Certificate.model_validate(doc), VerifyOptions())
    assert report.verified and report.strategy == "compositional"
    options = VerifyOptions.of(strategy="monolithic", time_limit_s=120)
    mono = verify_certificate(Certificate.model_validate(doc), options)
    assert mono.verified


def _config(**sep) -> TrainConfig:
    lo, hi = uniform_box(4, 0.3)
    from trainer.config import LossConfig, NetworkConfig

    return TrainConfig(vehicles=4, box_lower=tuple(lo), box_upper=tuple(hi), eps2=0.005, episodes=2, inner_steps=3,
                       batch=32, nets=NetworkConfig(lyapunov_form="separable", gains=(1.2, 8.0), u_max=5.0),
                       losses=LossConfig(guide_weight=0.01), separable=SeparableConfig(**sep))


@pytest.mark.slow
def test_trainer_networks_match_the_exported_certificate(tmp_path):
    rng = np.random.default_rng(7)
    t = SeparableForm(_config(decay=0.5), None, tmp_path, RunInfo(), start=True)
    with torch.no_grad():  # perturb the start so the check is not on a closed form
        for p in list(t.V.parameters()) + list(t.pi.parameters()):
            p.add_(0.01 * torch.randn_like(p))
    c = 0.5 ** np.arange(PROBE_VEHICLES)
    cert = Certificate.model_validate(t.docs.document(PROBE_VEHICLES, c, 1e-6))
    X = rng.uniform(-0.3, 0.3, size=(200, 2 * PROBE_VEHICLES))
    with torch.no_grad():
        v_torch = (t.V.w(torch.as_tensor(X.reshape(-1, 2))).numpy().reshape(200, PROBE_VEHICLES) @ c)
        Y, Z = X[:, :2], X[:, 2:4]
        pv = t.loss.pair_values(torch.as_tensor(Y), torch.as_tensor(Z), 0.5).numpy()
    sp = SeparableProblem.from_certificate(cert)
    np.testing.assert_allclose(v_torch, sp.V(X), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(pv, pair_values(sp, Y, Z, 0.5), rtol=1e-10, atol=1e-13)


@pytest.mark.slow
def test_separable_run_writes_a_verified_certificate(tmp_path):
    out = tmp_path / "run"
    code = main(["--lyapunov-form", "separable", "--vehicles", "6", "--box", "0.3", "--init-gains", "1.2", "8",
                 "--u-max", "5", "--eps2", "0.005", "--decay", "0.5", "--episodes", "2", "--inner-steps", "3",
                 "--hidden", "4", "--lyapunov-hidden", "4", "--supply-hidden", "4",
                 "--out", str(out), "--quiet"])
    assert code == 0
    cert = load_certificate(out / "checkpoint.json")
    assert cert.system.vehicles == 6 and cert.lyapunov.kind == "separable" and cert.metadata["verified"] is True
    meta = cert.metadata["separable"]["certified_decays"]
    assert min(meta.values()) >= 0.5  # at least the trained decay
    report = verify_certificate(cert, VerifyOptions())
    assert report.verified
    assert all(p.status is Status.VERIFIED for c in report.conditions.values() for p in c.parts)
    assert "--lyapunov-form separable" in cert.metadata["trainer"]["command"]
    assert json.loads((out / "checkpoint.json").read_text())["lyapunov"]["weights"][0] == 1.0
    # the state says the run is done: a resume stops at once, exit 0, nothing rewritten
    before = {name: (out / name).read_text() for name in ("checkpoint.json", "history.csv")}
    assert main(["--resume", "--episodes", "5", "--out", str(out), "--quiet"]) == 0
    assert {name: (out / name).read_text() for name in before} == before


@pytest.mark.slow
def test_paper_box_pairs_hold_at_small_q_only():
    """On the paper box (clamp +-5 active) the modal start's pair conditions hold at q = 0.02 and fail at
    q = 0.5 for every group: the pair MILPs handle the active clamp."""
    from trainer.separable import PAPER_BOX, linear_controller, modal_start, relative_tolerance, separable_doc
    from verifier.compiled.separable_parts import Part
    from verifier.strategies.compositional.milps import solve_part

    w, h = modal_start((1.2, 8.0), (1.0, 2.0), (0.01, 1.8))
    doc = separable_doc(3, w, h, np.ones(3), linear_controller((1.2, 8.0), 5.0), PAPER_BOX, 1e-3, 0.005)
    sp = SeparableProblem.from_certificate(Certificate.model_validate(doc))
    pairs = [p for p in sp.parts if p.kind == "pair"]
    assert [p.vehicles for p in pairs] == [(1,), (2,), (3,)]
    for part in pairs:
        for q, want in ((0.02, Status.VERIFIED), (0.5, Status.VIOLATED)):
            tol = relative_tolerance(sp, part)  # 1e-6 x the part's scale: within HiGHS's resolution there
            res = solve_part(sp, Part("pair", part.vehicles, part.pred, part.box, q=q), VerifyOptions(), tol, 60)
            assert res.status is want, (part.vehicles, q, res)
