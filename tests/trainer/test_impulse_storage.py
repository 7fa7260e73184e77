"""The impulse-response storage (``trainer.impulse_storage``, issue 23): its identity on dense samples, its
strict pair condition in float64, its decay against the ceiling q*, the verifier's proof at N = 3, and the
trainer's ``--lyapunov-form separable --storage impulse`` start."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from trainer.cli.flags import config_from_args
from trainer.cli.main import build_parser
from trainer.impulse_storage import build, impulse_storage, storage_layers, weights
from trainer.run.loop import Trainer
from trainer.separable import linear_controller, separable_doc
from verifier.claims.string_ceiling import loop_matrices, q_star
from verifier.compiled.separable_problem import SeparableProblem
from verifier.model.certificate import Certificate
from verifier.strategies.compositional.milps import pair_values

DT = 0.1
CASES = [((1.2, 8.0), 0.005), ((0.7, 8.9), 0.002), ((0.04, 2.4), 0.001)]


@pytest.mark.parametrize(("k", "eps2"), CASES)
def test_identity_on_dense_samples(k, eps2):
    """``W(F z + B v) <= (1 / mu) (W(z) - beta |K z|) + alpha |v|`` for all z, v (the module doc)."""
    s = impulse_storage(k, DT, eps2)
    K = np.asarray(k)
    _, B, F = loop_matrices(K, DT)
    rng = np.random.default_rng(0)
    Z = np.vstack([rng.normal(size=(100_000, 2)), rng.uniform(-1, 1, size=(100_000, 2)),
                   np.column_stack([np.linspace(-1, 1, 2001), np.zeros(2001)])])
    v = np.concatenate([rng.normal(size=200_000), np.zeros(2001)])
    lhs = s.w(Z @ F.T + np.outer(v, B))
    rhs = (s.w(Z) - s.beta * np.abs(Z @ K)) / s.mu + s.alpha * np.abs(v)
    assert np.all(lhs <= rhs * (1 + 1e-12) + 1e-15)


@pytest.mark.parametrize(("k", "eps2"), CASES)
def test_decay_lies_just_under_the_ceiling_and_approaches_it_with_m(k, eps2):
    qs = q_star(k, DT, eps2)
    decays = [impulse_storage(k, DT, eps2, terms=m, slack=0.0).decay for m in (1, 3, 10, 100, 2000)]
    assert all(d <= qs * (1 + 1e-12) for d in decays)
    assert np.all(np.diff(decays) >= -1e-14)
    assert decays[-1] == pytest.approx(qs, rel=1e-4)
    assert impulse_storage(k, DT, eps2).decay >= 0.998 * qs  # M = 10 with the default slack


def _doc(k: tuple[float, float], eps2: float, q: float, box: float, vehicles: int = 3) -> tuple[dict, object]:
    s = impulse_storage(k, DT, eps2)
    w_layers, h_layers = storage_layers(s, 0.0)
    doc = separable_doc(vehicles, w_layers, h_layers, weights(vehicles, q, q), linear_controller(k, 5.0),
                        ([-box] * 4, [box] * 4), 1e-3, eps2)
    return doc, s


@pytest.mark.parametrize(("k", "eps2"), CASES)
def test_pair_condition_is_strict_in_float64(k, eps2):
    """Through the verifier's own float64 forward pass, at the construction's decay: the pair value is below
    ``-(slack / 2) W(z) - sigma ||y||_1`` up to round-off, so never > 0, also where ``K y = 0`` or ``z = 0``
    (where the bare construction would hold with equality)."""
    box = 0.5 if k != (0.04, 2.4) else 2.0
    doc, s = _doc(k, eps2, 1.0, box)
    cert = Certificate.model_validate(doc)
    rng = np.random.default_rng(1)
    n = 50_000
    Y, Z = rng.uniform(-box, box, size=(n, 2)), rng.uniform(-box, box, size=(n, 2))
    K = np.asarray(k)
    null = np.array([-K[1], K[0]]) / np.abs(K).sum()  # K y = 0
    Y = np.vstack([Y, np.outer(np.linspace(-box, box, 501), null), Y[:501]])
    Z = np.vstack([Z, Z[:501], np.zeros((501, 2))])
    values = pair_values(SeparableProblem.from_certificate(cert), Y, Z, s.decay)
    slack = 1.0 - (1.0 - eps2) * s.mu  # the construction's extra rate, as a fraction of 1 / mu
    bound = -0.5 * slack * s.w(Z) / s.mu - s.sigma * np.abs(Y).sum(axis=1)
    assert np.all(values <= bound + 1e-12 * (s.w(Z) + s.h(Y)) + 1e-15)
    assert np.all(values[np.abs(Y).sum(axis=1) + np.abs(Z).sum(axis=1) > 1e-9] < 0.0)
    leader = pair_values(SeparableProblem.from_certificate(cert), None, Z, s.decay)
    assert np.all(leader[np.abs(Z).sum(axis=1) > 1e-9] < 0.0)


def test_gains_without_real_modes_or_too_slow_are_refused():
    with pytest.raises(ValueError, match="distinct real"):
        impulse_storage((1.0, 2.0), DT, 0.005)  # a double eigenvalue 0.9
    with pytest.raises(ValueError, match="decays slower"):
        impulse_storage((0.04, 2.4), DT, 0.005)  # slow mode 0.9983 > 1 - eps2


@pytest.mark.slow
def test_the_verifier_proves_the_construction_at_n3():
    res = build(3, (1.2, 8.0), 5.0, ([-0.5] * 4, [0.5] * 4), 0.005, steps=0)
    assert res.report.verified and res.report.strategy == "compositional"
    assert res.decay == res.construction_decay >= 0.99 * res.q_star
    c = np.asarray(res.doc["lyapunov"]["weights"])
    np.testing.assert_allclose(c[1:] / c[:-1], res.decay)


@pytest.mark.slow
def test_trainer_flag_starts_the_separable_trainer_from_the_construction(tmp_path):
    argv = ["--out", str(tmp_path / "run"), "--lyapunov-form", "separable", "--storage", "impulse",
            "--vehicles", "4", "--box", "0.5", "--init-gains", "1.2", "8", "--u-max", "5", "--eps2", "0.005",
            "--impulse-terms", "6", "--weight-margin", "0.001"]
    cfg = config_from_args(build_parser().parse_args(argv))
    assert cfg.separable.storage == "impulse" and cfg.separable.impulse_terms == 6
    assert cfg.separable.weight_margin == 0.001
    assert cfg.lyapunov_hidden == 2 * (6 + 2)  # the rows of W, mirrored
    t = Trainer(cfg, oracle=None, out_dir=tmp_path / "run").form
    s = impulse_storage((1.2, 8.0), DT, 0.005, terms=6)
    Z = np.random.default_rng(2).uniform(-0.5, 0.5, size=(500, 2))
    with torch.no_grad():
        np.testing.assert_allclose(t.V.w(torch.as_tensor(Z)).numpy(), s.w(Z), rtol=1e-12)
        np.testing.assert_allclose(t.V.supply(torch.as_tensor(Z)).numpy(), s.h(Z), rtol=1e-12)
        np.testing.assert_allclose(t.pi(torch.as_tensor(Z)).numpy().ravel(), Z @ np.array([1.2, 8.0]), rtol=1e-12)
    bare = config_from_args(build_parser().parse_args(argv[:6]))  # the flag alone: M = 10, W wide enough
    assert bare.separable.storage == "impulse" and bare.lyapunov_hidden == 24
    assert config_from_args(build_parser().parse_args(argv[:4])).separable.storage == "modal"
