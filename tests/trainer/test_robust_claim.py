"""Algorithm 1 with the leader's bound (issue 30, ``trainer.learning.robust_claim``): the robust sublevel certificate,
the loss term, its counterexamples with a_0, and bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from trainer.cli.flags import config_from_args
from trainer.cli.main import build_parser, main
from trainer.learning.learner import extra_terms
from trainer.learning.robust_claim import FACE_POINTS, FACE_SEED, RobustTerm, robust_certificate
from trainer.learning.sampling import on_faces
from trainer.model import models
from verifier.claims.robust import ROBUST_INVARIANCE, ROBUST_LEVEL
from verifier.compiled.problem import Problem
from verifier.model.certificate_io import parse_certificate
from verifier.options import VerifyOptions
from verifier.verify import verify_certificate


def _config(*more: str):
    return config_from_args(build_parser().parse_args(["--out", "x", "--vehicles", "1", "--box", "paper", *more]))


def test_the_bound_defaults_to_zero_and_adds_no_term():
    cfg = _config()
    assert cfg.leader_accel_max == 0.0
    assert not any(isinstance(t, RobustTerm) for t in extra_terms(cfg, np.random.default_rng(0)))
    assert any(isinstance(t, RobustTerm) for t in extra_terms(_config("--leader-accel-max", "1"),
                                                              np.random.default_rng(0)))


@pytest.mark.parametrize("more", [["--leader-accel-max", "-1"], ["--leader-accel-max", "nan"],
                                  ["--leader-accel-max", "1", "--lyapunov-form", "separable"]])
def test_bad_input_is_one_line(tmp_path, capsys, more):
    assert main(["--vehicles", "1", "--box", "paper", "--out", str(tmp_path / "run"), *more]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: leader_accel_max (--leader-accel-max)") and "\n" not in err
    assert not (tmp_path / "run").exists()


def test_the_certificate_is_the_robust_sublevel_claim_at_the_faces_level():
    """rho = fraction * min V over the seeded face points, recomputed here from the float64 V."""
    torch.manual_seed(0)
    cfg = _config("--leader-accel-max", "0.5", "--robust-level-fraction", "0.9")
    nets = models.build(cfg)
    from trainer.run.checkpoint import certificate

    lo, hi = cfg.box(1.0)
    cert = certificate(cfg, nets, lo, hi)
    assert cert.system.leader_accel_max == 0.5 and cert.claim is not None
    problem = Problem.from_certificate(cert)
    faces = on_faces(np.random.default_rng(FACE_SEED), lo, hi, FACE_POINTS)
    assert cert.claim.rho == pytest.approx(0.9 * problem.V(faces).min(), rel=1e-12)
    plain = certificate(_config(), nets, lo, hi)
    assert plain.claim is None and plain.system.leader_accel_max is None
    again = robust_certificate(plain, 0.5, 0.9)
    assert again.claim.rho == cert.claim.rho


def test_the_term_is_positive_where_the_robust_claim_fails():
    """An independent case: V = the box gauge max(|x1|/2, |x2|/5) (an l1 net would not be exact; a module
    here) with pi = 0: f(x, a_0) = (x1 + dt x2, x2 + dt a_0); on S = {V <= 0.95 * 1} a point of S's
    top face x2 = 4.75 goes to 4.75 + 0.1 a_0, inside the level for a_0 = 0 but not for a_0 = +1 (4.85 > 4.75)."""
    cfg = _config("--leader-accel-max", "1", "--robust-margin", "0")
    term = RobustTerm(cfg, np.random.default_rng(0))

    class Gauge(torch.nn.Module):
        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return torch.maximum(x[:, 0].abs() / 2.0, x[:, 1].abs() / 5.0)

    class Zero(torch.nn.Module):
        u_max = 5.0

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return x[:, :1] * 0.0

    nets = models.Networks(Gauge(), Zero())
    assert float(term(nets)) > 0.0
    term.a_max = 0.0
    term.fraction = 0.5  # with pi = 0 the spacing error drifts (x1 + dt x2): not invariant even at a_0 = 0
    assert float(term(nets)) > 0.0


def test_a_robust_counterexample_with_its_a0_goes_into_the_term():
    cfg = _config("--leader-accel-max", "1")
    term = RobustTerm(cfg, np.random.default_rng(0))
    x, d = np.array([0.5, -1.0]), np.array([-1.0, 0.0])
    term.add(x, d)
    assert len(term.pairs) == 1 + cfg.neighbourhood
    assert np.array_equal(term.pairs.points[0], x) and (term.pairs.disturbances == d).all()


@pytest.mark.slow
def test_a_short_robust_run_writes_a_certificate_whose_robust_claim_the_verifier_evaluates(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["--vehicles", "1", "--box", "paper", "--episodes", "1", "--inner-steps", "5", "--train-epochs",
                 "1", "--leader-accel-max", "1", "--initial-scale", "1", "--time-limit-s", "30", "--out", str(out)])
    assert code in (0, 3)  # 3: no certificate on the target box within the episode (not the point here)
    cert = parse_certificate(json.loads((out / "checkpoint.json").read_text()))
    assert cert.system.leader_accel_max == 1.0 and cert.claim is not None
    report = verify_certificate(cert, VerifyOptions.of(workers=1, time_limit_s=30))
    assert {ROBUST_INVARIANCE, ROBUST_LEVEL} <= set(report.conditions)
    assert report.guarantee is not None and report.guarantee.leader_accel_max == 1.0
    assert "robust_level" in capsys.readouterr().err  # the progress line names the robust conditions
