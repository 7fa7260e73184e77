"""The long-platoon guide loss: its rollout against the platoon simulator, and each term's direction."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from platoon.controllers.linear import LinearFeedback
from platoon.profiles import RampProfile
from platoon.scenarios import Noise, Scenario
from platoon.simulator import simulate, trial_noise
from trainer.learning.guide import (
    GuideConfig,
    GuideEpisodes,
    guide_terms,
    leader_velocities,
    long_platoon_loss,
    rollout,
    sample_episodes,
)
from trainer.model.linear_init import controller_layers
from trainer.model.models import DTYPE, ControllerNet

DT = 0.1
SMALL = GuideConfig(vehicles=6, episodes=3, duration=4.0, string_stride=2)


def linear_pi(k: tuple[float, float], u_max: float = 5.0, hidden: int = 8) -> ControllerNet:
    pi = ControllerNet(hidden, 0.1, bias=False, u_max=u_max)
    pi.set_weights(controller_layers(k, hidden, 0.1))
    return pi


def test_rollout_matches_the_platoon_simulator():
    """Same leader, fleet and noise: the torch rollout reproduces platoon.simulator in float64."""
    scenario = Scenario(
        name="t", description="", vehicles=7, headway=5.0, dt=0.1, duration=6.0, tau_range=(0.2, 0.8),
        profile=RampProfile(v0=20.0, waypoints=((1.0, 23.0, 2.0), (3.0, 18.0, 3.0))),
        noise=Noise(dyn_pos=0.01, dyn_vel=0.02, sense_pos=0.05, sense_vel=0.05),
    )
    k = (0.8, 7.5)
    ref = simulate(scenario, LinearFeedback(k, bounds=(-5.0, 5.0)), trials=2, seed=3)
    episodes = GuideEpisodes(
        leader_v=np.stack([ref.reference.v] * 2),
        tau=np.stack([ref.tau] * 2),
        noise=np.stack([trial_noise(scenario, 3, j) for j in range(2)]),
        x0=np.zeros((2, 7, 2)),
    )
    with torch.no_grad():
        traj = rollout(linear_pi(k), episodes, scenario.headway, scenario.dt)
    offset = ref.reference.p[0]  # the simulator's leader starts at p0; the rollout's at 0
    np.testing.assert_allclose(traj.p.numpy() + offset, ref.p, atol=1e-9)
    np.testing.assert_allclose(traj.v.numpy(), ref.v, atol=1e-9)
    np.testing.assert_allclose(traj.u.numpy(), ref.u, atol=1e-9)
    assert np.abs(ref.u).max() > 1.0  # the test exercises real transients


def test_initial_error_state_is_x0():
    cfg = dataclasses.replace(SMALL, dyn_pos=0.0, dyn_vel=0.0, sense_pos=0.0, sense_vel=0.0,
                              init_spacing=0.3, init_velocity=0.2)
    eps = sample_episodes(cfg, DT, np.random.default_rng(1))
    assert np.abs(eps.x0).min() > 0
    with torch.no_grad():
        traj = rollout(linear_pi((1.2, 8.0)), eps, cfg.headway, DT)
    np.testing.assert_allclose(traj.gaps()[:, 0].numpy() - cfg.headway, eps.x0[..., 0], atol=1e-12)
    np.testing.assert_allclose(traj.velocity_errors()[:, 0].numpy(), eps.x0[..., 1], atol=1e-12)


def test_leader_profiles_are_random_pulses_within_limits():
    cfg = GuideConfig(episodes=64, duration=20.0, brake_probability=1.0)
    v = leader_velocities(cfg, DT, np.random.default_rng(0))
    assert v.shape == (64, cfg.steps(DT) + 1)
    assert np.all(v[:, 0] == cfg.v0)
    a = np.diff(v, axis=1) / DT
    bound = cfg.pulse_accel * 8 + cfg.brake_decel[1]  # a few overlapping pulses at most
    assert np.all(np.abs(a) <= bound + 1e-9)
    assert np.all(v >= cfg.speed_range[0]) and np.all(v <= cfg.speed_range[1])
    # every episode brakes; a pulse can overlap the braking, so most (not all) reach the braking's rate
    assert (a.min(axis=1) < 0).all() and (a.min(axis=1) <= -cfg.brake_decel[0] + 1e-9).mean() > 0.75
    assert len({round(float(x), 6) for x in v[:, -1]}) > 50  # distinct episodes
    again = leader_velocities(cfg, DT, np.random.default_rng(0))
    np.testing.assert_array_equal(v, again)


def test_string_term_separates_string_stable_from_unstable_gains():
    """k = (1.2, 8) barely amplifies (peak |T| about 1.018); k = (2, 3) does (it collides in paper-100)."""
    cfg = GuideConfig(vehicles=50, episodes=4, duration=20.0)
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    with torch.no_grad():
        stiff = long_platoon_loss(linear_pi((1.2, 8.0)), cfg, DT, rng_a)
        soft = long_platoon_loss(linear_pi((2.0, 3.0)), cfg, DT, rng_b)
    assert soft.string.item() > 2 * stiff.string.item()
    assert soft.spacing.item() > 10 * stiff.spacing.item()


def test_safety_hinge_is_zero_with_room_and_positive_when_close():
    cfg = dataclasses.replace(SMALL, dyn_pos=0.0, dyn_vel=0.0, sense_pos=0.0, sense_vel=0.0,
                              pulse_rate=0.0, brake_probability=0.0, init_spacing=0.0, init_velocity=0.0)
    eps = sample_episodes(cfg, DT, np.random.default_rng(0))
    with torch.no_grad():
        calm = guide_terms(rollout(linear_pi((1.2, 8.0)), eps, cfg.headway, DT), cfg, DT)
        close = dataclasses.replace(eps, x0=np.broadcast_to([-4.0, -1.0], eps.x0.shape).copy())
        tight = guide_terms(rollout(linear_pi((1.2, 8.0)), close, cfg.headway, DT), cfg, DT)
    assert calm.safety.item() == 0.0 and calm.spacing.item() == 0.0 and calm.accel.item() == 0.0
    assert tight.safety.item() > 0.0


def test_comfort_hinges_are_free_below_their_thresholds():
    cfg = dataclasses.replace(SMALL, dyn_pos=0.0, dyn_vel=0.0, sense_pos=0.0, sense_vel=0.0,
                              pulse_rate=0.0, brake_probability=0.0, init_velocity=0.0, init_spacing=0.1)
    eps = sample_episodes(cfg, DT, np.random.default_rng(0))
    with torch.no_grad():
        gentle = guide_terms(rollout(linear_pi((0.5, 2.0)), eps, cfg.headway, DT), cfg, DT)
        noisy_cfg = dataclasses.replace(cfg, sense_vel=0.2)
        noisy_eps = sample_episodes(noisy_cfg, DT, np.random.default_rng(0))
        jumpy = guide_terms(rollout(linear_pi((0.5, 8.0)), noisy_eps, cfg.headway, DT), noisy_cfg, DT)
    # |u| <= 0.5 * 0.1 * 6 and the jerk of that start stays below 1 m/s^3 here
    assert gentle.accel.item() == 0.0
    assert jumpy.jerk.item() > 0.0 and jumpy.accel.item() > 0.0


def test_gradient_reaches_the_controller_and_an_episode_takes_seconds():
    pi = linear_pi((1.2, 8.0), hidden=32)
    terms = long_platoon_loss(pi, GuideConfig(vehicles=30, episodes=2, duration=15.0, init_spacing=0.3),
                              DT, np.random.default_rng(0))
    terms.total.backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in pi.parameters())
    assert sum(float(p.grad.abs().sum()) for p in pi.parameters()) > 0
    assert set(terms.as_floats()) == {"safety", "spacing", "velocity", "accel", "jerk", "string"}


@pytest.mark.parametrize(
    "change",
    [{"vehicles": 1}, {"tau_range": (0.5, 0.2)}, {"w_safe": -1.0}, {"duration": 0.0},
     {"brake_probability": 2.0}, {"headway": 0.0}, {"vehicles": 10, "string_stride": 10}],
)
def test_bad_options_are_refused(change):
    with pytest.raises(ValueError, match="guide"):
        GuideConfig(**change)


def test_episodes_shapes_are_checked():
    eps = sample_episodes(SMALL, DT, np.random.default_rng(0))
    bad = dataclasses.replace(eps, tau=eps.tau[:, :-1])
    with pytest.raises(ValueError, match="disagree"):
        rollout(linear_pi((1.2, 8.0)), bad, SMALL.headway, DT)
    assert torch.as_tensor(eps.noise).dtype == DTYPE


# -- wiring into the trainer ------------------------------------------------------------------------


def test_flags_and_toml_set_the_long_guide_group(tmp_path):
    from trainer.cli.flags import config_from_args
    from trainer.cli.main import build_parser

    argv = ["--out", "x", "--long-guide-weight", "0.5", "--long-guide-vehicles", "30",
            "--long-guide-tau-range", "0.3", "0.6", "--long-guide-w-jerk", "0.001"]
    cfg = config_from_args(build_parser().parse_args(argv))
    assert cfg.long_guide == GuideConfig(weight=0.5, vehicles=30, tau_range=(0.3, 0.6), w_jerk=0.001)
    toml = tmp_path / "c.toml"
    toml.write_text("[long_guide]\nweight = 0.5\nvehicles = 30\ntau_range = [0.3, 0.6]\nw_jerk = 0.001\n")
    assert config_from_args(build_parser().parse_args(["--out", "x", "--config", str(toml)])) == cfg
    assert config_from_args(build_parser().parse_args(["--out", "x"])).long_guide == GuideConfig()
    from trainer.config import TrainConfig

    assert TrainConfig.from_dict(cfg.as_dict()) == cfg  # resume and metadata round trip


def test_bad_long_guide_option_is_exit_2(tmp_path, capsys):
    from trainer.cli.main import main

    assert main(["--out", str(tmp_path / "r"), "--long-guide-vehicles", "1", "--quiet"]) == 2
    assert "guide: vehicles must be at least 2" in capsys.readouterr().err


@pytest.mark.slow
def test_the_learner_adds_the_term_only_when_weighted_and_never_in_repair():
    from tests.trainer.conftest import tiny_config
    from trainer.learning.learner import Learner, extra_terms
    from trainer.model.models import build

    rng = np.random.default_rng(0)
    assert extra_terms(tiny_config(), rng) == []
    cfg = tiny_config(long_guide=GuideConfig(weight=2.0, vehicles=12, episodes=2, duration=3.0, string_stride=3))
    nets = build(cfg)
    terms = extra_terms(cfg, rng)
    assert [t.name for t in terms] == ["long_guide"] and not terms[0].in_repair
    learner = Learner(cfg, nets, rng, terms)
    X = np.zeros((4, 2))
    full = learner.terms(X, X)
    assert set(full.extra) == {"long_guide"} and full.extra["long_guide"].item() > 0
    assert full.total.item() >= full.extra["long_guide"].item()
    # the weight is applied once: the term equals weight * the guide loss on the same episodes
    rng_a, rng_b = np.random.default_rng(3), np.random.default_rng(3)
    with torch.no_grad():
        weighted = extra_terms(cfg, rng_a)[0](nets).item()
        plain = long_platoon_loss(nets.pi, cfg.long_guide, cfg.dt, rng_b).total.item()
    assert weighted == pytest.approx(2.0 * plain, rel=1e-12)
    # train(D) minimises the repair terms only and does not even evaluate the guide rollout
    terms[0].last = {}
    repair = learner.terms(X, X, repair=True)
    assert repair.extra == {} and terms[0].last == {}
    learner.terms(X, X)
    assert set(terms[0].last) == {"safety", "spacing", "velocity", "accel", "jerk", "string"}
