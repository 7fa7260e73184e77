"""``python -m trainer --system SYSTEM.json`` (issue 33 item 5): Algorithm 1 on an own linear system."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from trainer.cli.flags import config_from_args
from trainer.cli.main import build_parser, main
from trainer.config import TrainConfig
from trainer.model.dynamics import LinearDynamics
from trainer.model.linear_init import induced_l1
from trainer.model.linear_plant import LinearPlant, plant_start
from trainer.model.models import build
from verifier.compiled.problem import Problem
from verifier.model.certificate_io import load_certificate

ROOT = Path(__file__).resolve().parents[2]
PENDULUM = ROOT / "examples" / "pendulum_system.json"
COUPLED = ROOT / "examples" / "coupled3_system.json"


def _config(*argv: str) -> TrainConfig:
    return config_from_args(build_parser().parse_args(["--out", "x", *argv]))


def test_the_file_sets_the_plant_box_margins_and_clamp():
    cfg = _config("--system", str(PENDULUM), "--hidden", "6")
    assert cfg.plant == LinearPlant(((1.0, 0.1), (0.981, 1.0)), ((0.0,), (0.1,)))
    assert cfg.state_dim == 2 and cfg.controller_shape == (2, 1) and cfg.lyapunov_hidden == 6
    assert cfg.box_upper == (0.5, 0.5) and (cfg.eps1, cfg.eps2, cfg.nets.u_max) == (0.01, 0.01, 20.0)
    assert TrainConfig.from_dict(json.loads(json.dumps(cfg.as_dict()))) == cfg  # --resume reads it back
    three = _config("--system", str(COUPLED))
    assert three.controller_shape == (3, 2) and three.lyapunov_hidden == 8  # l1: [T; -T] needs 2n = 6 <= 8


def test_a_platoon_file_sets_vehicles_dt_and_box(tmp_path):
    path = tmp_path / "platoon.json"
    path.write_text(json.dumps({"system": {"kind": "platoon", "vehicles": 3, "dt": 0.2},
                                "region": {"lower": [-1.0] * 6, "upper": [1.0] * 6}, "eps1": 0.02, "eps2": 0.01}))
    cfg = _config("--system", str(path), "--init-gains", "1", "2")
    assert cfg.plant is None and (cfg.vehicles, cfg.dt, cfg.eps1) == (3, 0.2, 0.02)


@pytest.mark.parametrize(("flags", "needle"), [
    (["--vehicles", "3", "--dt", "0.2", "--w-safe", "2"], "platoon only: --vehicles, --dt, --w-safe"),
    (["--lyapunov-form", "separable"], "platoon only: --lyapunov-form separable"),
    (["--init-controller", "x.json"], "platoon only: --init-controller"),
    (["--long-guide-weight", "1"], "platoon only: --long-guide-weight"),
    (["--box", "1", "--eps2", "0.1"], "sets --box, --eps2"),
    (["--u-max", "3"], "sets --u-max"),
])
def test_platoon_only_and_doubled_options_are_refused_in_one_line(flags, needle, capsys, tmp_path):
    assert main(["--system", str(PENDULUM), "--out", str(tmp_path / "run"), *flags]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and not (tmp_path / "run").exists()


def test_a_bad_system_file_names_the_field(tmp_path, capsys):
    path = tmp_path / "s.json"
    path.write_text(json.dumps({"system": {"kind": "linear", "A": [[1.0]], "B": [[1.0]]},
                                "region": {"lower": [-1.0, -1.0], "upper": [1.0, 1.0]}, "eps1": 0.0, "eps2": 0.0,
                                "output_bounds": {"lower": [-1.0], "upper": [2.0]}}))
    assert main(["--system", str(path), "--out", str(tmp_path / "run")]) == 2
    assert "region.lower: expected the state dimension 1, got 2" in capsys.readouterr().err


def test_the_lqr_start_contracts_as_its_closed_form_says():
    """Pendulum: real eigenvalues, so ||T M T^-1||_1 = max |lambda| exactly; the coupled 3-state system has a
    complex pair: at most sqrt(2) |lambda|.  Sampled: ||T M x||_1 <= c ||T x||_1 and ||T x||_1 >= 4 eps1 ||x||_1."""
    X = np.random.default_rng(0).uniform(-1, 1, size=(2000, 3))
    for path, n in ((PENDULUM, 2), (COUPLED, 3)):
        plant = _config("--system", str(path)).plant
        A, B = plant.arrays()
        K, lin = plant_start(plant, 0.01)
        M = A + B @ K
        lam = np.abs(np.linalg.eigvals(M))
        assert lam.max() < 1 and lin.contraction <= np.sqrt(2) * lam.max() + 1e-12
        if n == 2:
            assert lin.contraction == pytest.approx(lam.max(), rel=1e-9)
        x = X[:, :n]
        TV = np.abs(x @ lin.T.T).sum(axis=1)
        assert np.all(np.abs(x @ M.T @ lin.T.T).sum(axis=1) <= lin.contraction * TV * (1 + 1e-12))
        assert np.all(0.04 * np.abs(x).sum(axis=1) * (1 - 1e-12) <= TV)
        assert induced_l1(lin.T @ M @ np.linalg.inv(lin.T)) == pytest.approx(lin.contraction)


def test_the_start_networks_are_k_x_and_the_l1_norm_and_the_dynamics_a_x_plus_b_u():
    cfg = _config("--system", str(COUPLED))
    torch.manual_seed(0)
    nets = build(cfg)
    K, lin = plant_start(cfg.plant, cfg.eps1)
    X = np.random.default_rng(1).uniform(-1, 1, size=(500, 3))
    t = torch.as_tensor(X)
    with torch.no_grad():
        u = nets.pi(t).numpy()
        v = nets.V(t).numpy()
        nxt = LinearDynamics(cfg.plant).closed_loop(nets.pi, t).numpy()
    A, B = cfg.plant.arrays()
    np.testing.assert_allclose(u, np.clip(X @ K.T, -5, 5), atol=1e-12)
    np.testing.assert_allclose(v, np.abs(X @ lin.T.T).sum(axis=1), rtol=1e-12)
    np.testing.assert_allclose(nxt, X @ A.T + np.clip(X @ K.T, -5, 5) @ B.T, atol=1e-12)


@pytest.mark.slow
def test_one_episode_writes_a_linear_certificate_the_verifier_accepts(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["--system", str(PENDULUM), "--out", str(out), "--episodes", "1", "--quiet",
                 "--hidden", "4", "--inner-steps", "5", "--train-epochs", "1"])
    assert code == 3  # one episode: the first curriculum box, not yet the target
    cert = load_certificate(out / "checkpoint.json")
    assert cert.system.kind == "linear" and cert.controller.output_bounds.upper == [20.0]
    assert cert.metadata["verified"] is True and cert.region.upper == [0.125, 0.125]
    p = Problem.from_certificate(cert)
    X = np.random.default_rng(2).uniform(-0.125, 0.125, size=(4000, 2))
    assert p.decrease_violation(X).max() <= 0 and p.positivity_violation(X).max() <= 0
    assert "certified box scale 0.250" in capsys.readouterr().err
