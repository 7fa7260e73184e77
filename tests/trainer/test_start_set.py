"""trainer.start_set: the contractive start, the certificate it writes, and the fit's losses (issue 22)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from trainer.cli.flags import config_from_args
from trainer.cli.main import build_parser
from trainer.learning.learner import StartSetTerm, extra_terms
from trainer.learning.losses import start_set_loss
from trainer.start_set import StartSetConfig, certificate, contractive_forms, fit, paper_half_widths
from verifier.compiled.linear import platoon_matrices
from verifier.compiled.problem import Problem
from verifier.model.polyhedral import max_abs


@pytest.mark.parametrize("vehicles", [1, 2])
def test_contractive_forms_contract_the_unclamped_loop(vehicles):
    config = StartSetConfig(vehicles=vehicles)
    lam = 0.992
    F = contractive_forms(config, lam, directions=20000)
    A, B = platoon_matrices(vehicles, config.dt)
    M = A + B @ np.kron(np.eye(vehicles), np.asarray(config.gains)[None, :])
    X = np.random.default_rng(0).normal(size=(20000, 2 * vehicles))
    assert (max_abs(F, X @ M.T) <= lam * max_abs(F, X) * (1 + 1e-9)).mean() > 0.999
    b = paper_half_widths(vehicles)
    assert (max_abs(F, X) >= (np.abs(X) / b).max(axis=1) - 1e-12).all()  # {V <= 1} lies in the box


def test_the_certificate_carries_the_sublevel_claim():
    config = StartSetConfig(vehicles=2)
    C = contractive_forms(config, 0.992, directions=5000)
    cert = certificate(C, 0.8, config, {"trainer": {"command": "x"}})
    assert cert.claim is not None and cert.claim.rho == 0.8
    problem = Problem.from_certificate(cert)
    X = np.random.default_rng(1).uniform(problem.lower, problem.upper, size=(1000, 4))
    assert np.allclose(problem.V(X), max_abs(C, X))


@pytest.mark.slow
def test_a_short_fit_lowers_the_start_loss():
    config = StartSetConfig(vehicles=1, steps=30, samples=512)
    C0 = contractive_forms(config, 0.992, directions=5000) / 0.4  # V = 1.64 at the corners of 0.5 * box
    corners = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]]) * paper_half_widths(1)
    target = 0.5
    C = fit(C0, config, target, np.zeros((0, 2)), seed=0)
    assert max_abs(C, target * corners).max() < max_abs(C0, target * corners).max()


def test_the_start_set_loss_is_zero_iff_the_target_box_lies_in_the_level_set():
    """``V = ||x||_inf``-like on [-1, 1]^2: max over s * box is s, min on the boundary 1."""
    class Inf(torch.nn.Module):
        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return x.abs().max(dim=1).values

    corners = torch.tensor([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]], dtype=torch.float64)
    boundary = torch.tensor([[1.0, 0.3], [-0.2, 1.0], [0.5, -1.0]], dtype=torch.float64)
    assert float(start_set_loss(Inf(), 0.9 * corners, boundary)) == 0.0
    assert float(start_set_loss(Inf(), 1.2 * corners, boundary)) == pytest.approx(0.2)


def test_the_flag_turns_the_term_on():
    cfg = config_from_args(build_parser().parse_args(["--out", "x", "--vehicles", "1", "--start-set-target", "0.4"]))
    assert cfg.losses.start_set_target == 0.4
    terms = extra_terms(cfg, np.random.default_rng(0))
    assert any(isinstance(t, StartSetTerm) for t in terms)
    off = config_from_args(build_parser().parse_args(["--out", "x", "--vehicles", "1"]))
    assert not any(isinstance(t, StartSetTerm) for t in extra_terms(off, np.random.default_rng(0)))


def test_help_describes_every_option_with_its_default(capsys):
    """Issue 32 item 2: every flag has a description and its default; the progress lines are explained."""
    from trainer.start_set import build_parser as start_set_parser

    parser = start_set_parser()
    for action in parser._actions:
        if action.dest in ("help", "out"):
            continue
        assert action.help and "default:" in action.help, action.dest
    with pytest.raises(SystemExit):
        parser.parse_args(["--help"])
    text = capsys.readouterr().out
    assert "round R/ROUNDS, level try T/TRIES" in text and "bisected" in text


def test_out_in_a_missing_folder_is_created_before_training(tmp_path, monkeypatch):
    """Issue 32 item 3: the folder of --out is created (or refused in one line) before any training."""
    import trainer.start_set as start_set

    seen = {}

    def fake_run(config, out, command):
        seen["folder"] = out.parent.is_dir()
        return None, None

    monkeypatch.setattr(start_set, "run", fake_run)
    out = tmp_path / "new" / "deeper" / "start.json"
    assert start_set.main(["--steps", "0", "--rounds", "1", "--out", str(out)]) == 1
    assert seen == {"folder": True}


@pytest.mark.parametrize("case", ["file-as-folder", "a-folder"])
def test_out_that_cannot_be_written_is_refused_in_one_line(tmp_path, monkeypatch, capsys, case):
    import trainer.start_set as start_set

    monkeypatch.setattr(start_set, "run", lambda *a: pytest.fail("trained although --out cannot be written"))
    if case == "file-as-folder":
        (tmp_path / "plain").write_text("x")
        out = tmp_path / "plain" / "start.json"
    else:
        out = tmp_path
    assert start_set.main(["--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("python -m trainer.start_set: error: --out") and "\n" not in err and "Traceback" not in err


@pytest.mark.parametrize("vehicles", [1, 2, 3])
def test_committed_start_set_certificates_carry_metadata_verified(vehicles):
    """Issue 32 item 5: start_n* carry ``metadata.verified`` and the verifier's verdicts, as the trainer's
    checkpoints do (CI re-verifies the claims themselves: ``python -m verifier check checkpoints/``)."""
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "checkpoints" / f"start_n{vehicles}.json"
    meta = json.loads(path.read_text())["metadata"]
    assert meta["verified"] is True
    assert {k: v["status"] for k, v in meta["verifier"].items()} == {
        "positivity": "verified", "decrease": "verified", "invariance": "verified"}
