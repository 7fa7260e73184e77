"""The start-set trainer's settings (``python -m trainer.start_set``, issue 22; the leader bound, issue 30).

``StartSetConfig`` writes every default once (the flags and their help are derived from its fields),
``config_error`` says in one line why a configuration cannot be trained, ``paper_half_widths`` is the paper's
box.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trainer.config import opt


@dataclass(frozen=True)
class StartSetConfig:
    """The fit's settings (defaults written once; the flags and their help are derived from these fields)."""

    vehicles: int = opt(1, "N, the platoon's vehicles (the state has 2N coordinates)")
    start_set_target: float = opt(0.5, "the start set s* the curriculum ends at (a fraction of the box)")
    initial_target: float = opt(0.3, "the start set s* the first round aims at (a fraction of the box)")
    forms: int = opt(0, "small random rows of V added to the contractive facets (0: none)")
    gains: tuple[float, float] = opt((1.2, 8.0), "the controller u = k . x_i: k for the spacing and the velocity "
                                                 "error", metavar=("K_SPACING", "K_VELOCITY"))
    u_max: float = opt(5.0, "the controller's clamp |u| <= u_max [m/s^2]")
    dt: float = opt(0.1, "the sampling time of the model [s]")
    eps1: float = opt(0.04, "the certificate's positivity margin: V(x) >= eps1 ||x||_1")
    eps2: float = opt(0.005, "the certificate's decrease rate: V(f(x)) <= (1 - eps2) V(x) on S")
    margin: float = opt(0.004, "the margin every hinge loss trains beyond the claim")
    steps: int = opt(600, "Adam steps per round (0: no training, verify the start only)")
    rounds: int = opt(4, "rounds of fit, sampled level and verification (the curriculum's length)")
    samples: int = opt(4096, "uniform points of the box per Adam step")
    lr: float = opt(3e-3, "Adam's learning rate")
    seed: int = opt(0, "the seed of the random rows and the training points")
    time_limit_s: float = opt(300.0, "the verifier's time limit per condition [s]")
    level_tries: int = opt(8, "verifications per round: the bisection on the level rho (see Progress)")
    leader_accel_max: float = opt(0.0, "the leader's acceleration bound a_max [m/s^2]: train and certify S "
                                       "robustly invariant for every |a_0| <= a_max (0: the leader at constant "
                                       "speed)")


def paper_half_widths(vehicles: int) -> np.ndarray:
    """The paper's box: (2 m, 5 m/s) for vehicle 1, (2 m, 2 m/s) for the followers; shape ``(2N,)``."""
    return np.array([2.0, 5.0] + [2.0, 2.0] * (vehicles - 1))


def config_error(config: StartSetConfig) -> str | None:
    """Why ``config`` cannot be trained (one line), None where it can."""
    a = config.leader_accel_max
    if not np.isfinite(a) or a < 0.0:
        return f"--leader-accel-max {a:g}: the leader's acceleration bound must be a finite number >= 0 [m/s^2]"
    return None
