"""Shared fixtures of the trainer's tests: small configs, torch on one thread."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


def tiny_config(**overrides):
    """N=1 on a small box, few episodes: finishes in seconds."""
    from trainer.config import OracleConfig, TrainConfig, uniform_box

    lo, hi = uniform_box(1, 0.5)
    base = dict(
        vehicles=1,
        box_lower=tuple(lo),
        box_upper=tuple(hi),
        episodes=6,
        inner_steps=10,
        train_epochs=2,
        initial_scale=0.5,
        growth=2.0,
        sampled_checks=512,
        oracle=OracleConfig(time_limit_s=20.0),
        batch=64,
    )
    base.update(overrides)
    return TrainConfig(**base)
