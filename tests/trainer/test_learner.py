"""The loss assembly's place for extra terms, models.build, the atomic checkpoint write."""

from __future__ import annotations

import json
from dataclasses import dataclass, replace

import numpy as np
import pytest
import torch

from tests.trainer.conftest import tiny_config
from trainer.learning.dataset import ViolationSet
from trainer.learning.learner import Learner
from trainer.model import models
from trainer.model.models import L1LyapunovNet, LyapunovNet, MirroredControllerNet, Networks
from trainer.run.checkpoint import certificate, write_checkpoint
from verifier.compiled.problem import Problem
from verifier.model.certificate_io import load_certificate


@dataclass
class _PushGains:
    """An extra term: pull pi(1, 0) towards 2 (weighted 1)."""

    name: str = "push"
    in_repair: bool = False

    def __call__(self, networks: Networks) -> torch.Tensor:
        x = torch.tensor([[1.0, 0.0]], dtype=torch.float64)
        return (networks.pi(x)[0] - 2.0) ** 2


@pytest.mark.slow
def test_an_extra_term_enters_the_inner_loop_and_optionally_train_on_D():
    cfg = tiny_config()
    torch.manual_seed(0)
    nets = models.build(cfg)
    learner = Learner(cfg, nets, np.random.default_rng(0), [_PushGains()])
    lo, hi = cfg.box(1.0)
    X = learner.box_points(lo, hi, 32)
    terms = learner.terms(X, X[:4])
    assert set(terms.extra) == {"push"} and terms.extra["push"].item() > 0
    assert terms.total.item() == pytest.approx(
        (terms.lyapunov + terms.guide + terms.clamp).item() + terms.extra["push"].item()
    )
    assert terms.repair.item() == pytest.approx((terms.lyapunov + terms.clamp).item())
    terms = Learner(cfg, nets, np.random.default_rng(0), [_PushGains(in_repair=True)]).terms(X, X[:4])
    assert terms.repair.item() == pytest.approx((terms.lyapunov + terms.clamp).item() + terms.extra["push"].item())
    before = nets.pi(torch.tensor([[1.0, 0.0]], dtype=torch.float64)).item()
    learner.inner_loop(hi * 0.9, lo, hi, ViolationSet(2))
    after = nets.pi(torch.tensor([[1.0, 0.0]], dtype=torch.float64)).item()
    assert abs(after - 2.0) < abs(before - 2.0)


def test_build_follows_the_config():
    cfg = tiny_config()
    nets = models.build(cfg)
    assert isinstance(nets.V, L1LyapunovNet)
    cert = certificate(cfg, nets, *cfg.box(1.0))
    np.testing.assert_allclose(Problem.from_certificate(cert).u([[0.1, -0.2]]), [[1.0 * 0.1 + 2.0 * -0.2]], atol=1e-12)
    cfg = replace(
        cfg, nets=replace(cfg.nets, lyapunov_form="mlp", mirrored_controller=True, u_max=2.0, gains=(0.25, 1.0))
    )
    nets = models.build(cfg)
    assert type(nets.V) is LyapunovNet and isinstance(nets.pi, MirroredControllerNet) and nets.pi.u_max == 2.0
    cert = certificate(cfg, nets, *cfg.box(1.0))
    assert cert.controller.output_bounds.upper == [2.0]
    np.testing.assert_allclose(Problem.from_certificate(cert).u([[0.1, -0.2]]), [[0.25 * 0.1 + 1.0 * -0.2]], atol=1e-12)
    with pytest.raises(ValueError, match="unknown lyapunov_form"):
        models.build(replace(cfg, nets=replace(cfg.nets, lyapunov_form="nope")))


def test_checkpoint_writes_are_atomic(tmp_path, monkeypatch):
    cfg = tiny_config()
    cert = certificate(cfg, models.build(cfg), *cfg.box(1.0), meta={"verified": True})
    write_checkpoint(tmp_path, cert, verified=True)
    good = (tmp_path / "checkpoint.json").read_text()

    def broken(self, *args, **kwargs):  # the disk fills up half-way through the temporary file
        raise OSError("No space left on device")

    monkeypatch.setattr(type(tmp_path), "write_text", broken)
    with pytest.raises(OSError):
        write_checkpoint(tmp_path, cert.model_copy(update={"metadata": {"verified": True, "episode": 2}}), True)
    monkeypatch.undo()
    assert (tmp_path / "checkpoint.json").read_text() == good
    assert load_certificate(tmp_path / "checkpoint.json").metadata == json.loads(good)["metadata"]
