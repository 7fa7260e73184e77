"""Typed options of a training run (frozen dataclasses; the CLI builds them, nothing else parses flags)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np

InitKind = Literal["linear", "random"]
LyapunovForm = Literal["l1", "mlp"]


def paper_box(vehicles: int) -> tuple[list[float], list[float]]:
    """The paper's final box: spacing and velocity errors up to 2 (m, m/s), the leader's velocity error up to 5."""
    upper = [2.0, 5.0] + [2.0, 2.0] * (vehicles - 1)
    return [-u for u in upper], upper


def uniform_box(vehicles: int, half_width: float) -> tuple[list[float], list[float]]:
    """``[-half_width, half_width]^(2N)``."""
    return [-half_width] * (2 * vehicles), [half_width] * (2 * vehicles)


@dataclass(frozen=True)
class NetworkConfig:
    """Architecture: two hidden layers each, leaky ReLU ``negative_slope``; V never has biases.

    ``controller_bias``: False gives the certification-friendly bias-free controller (positively
    homogeneous up to its clamp).  ``u_max``: the clamp |u| <= u_max [m/s^2].  ``init``: ``linear``
    starts from u = k^T x_i (``gains`` k) and V = ||T x||_1 with ``||T M T^-1||_1 <= contraction_target``
    where the grid reaches it (see ``linear_init``), ``random`` from PyTorch's default.  ``lyapunov_form``:
    ``l1`` trains V = ||T x||_1 (tied weights, needs ``lyapunov_hidden >= 4N``), ``mlp`` every weight.
    ``mirrored_controller``: hidden neurons in exact mirrored pairs (``models.MirroredControllerNet``),
    which the verifier encodes with one binary per pair.
    """

    hidden: int = 8
    lyapunov_hidden: int = 8
    lyapunov_form: LyapunovForm = "l1"
    negative_slope: float = 0.1
    controller_bias: bool = False
    mirrored_controller: bool = False
    u_max: float = 3.0
    init: InitKind = "linear"
    gains: tuple[float, float] = (1.0, 2.0)
    contraction_target: float = 0.95
    init_noise: float = 0.0


@dataclass(frozen=True)
class LossConfig:
    """Weights and margins of L_V (paper eq. 8) and L_pi (eq. 9).

    The trained margins are larger than the certified ``eps1``/``eps2``: positivity is trained with
    ``eps1 * pos_margin`` and decrease with ``eps2 + dec_margin``.  ``horizon`` H steps of dt.
    ``safe_distance`` and ``desired_distance`` in m (hardware section: 0.25 and 0.75).
    """

    lambda1: float = 1.0
    lambda2: float = 10.0
    pos_margin: float = 2.0
    dec_margin: float = 0.02
    guide_weight: float = 0.05
    horizon: int = 10
    safe_distance: float = 0.25
    desired_distance: float = 0.75
    w_safe: float = 10.0
    w_accel: float = 0.01
    w_jerk: float = 0.1
    w_stab: float = 1.0
    clamp_weight: float = 1.0
    clamp_headroom: float = 0.05
    weight_decay: float = 1e-6


@dataclass(frozen=True)
class TrainConfig:
    """A training run: Algorithm 1 with a box curriculum.

    ``box_lower``/``box_upper``: the target box (2N,) in (m, m/s) per vehicle; ``initial_scale``: the
    first curriculum box is this fraction of it, grown by ``growth`` after each certified episode.
    ``episodes``: the most outer iterations.  ``inner_steps``: the most simulation steps per episode
    (stops earlier once ``||x||_1 < stop_norm``).  ``train_epochs`` on D after a failed verification.
    ``time_limit_s`` per verifier call and condition; ``verify``: False trains without the verifier.
    ``rollback_after``: after this many consecutive episodes without a certificate, go back to the latest
    verified networks (0: never), multiplying the learning rate by ``rollback_lr_factor`` (at least lr/64).
    ``jump_to_target``: after each certificate on a smaller box, also verify the same networks on the target.
    """

    vehicles: int
    box_lower: tuple[float, ...]
    box_upper: tuple[float, ...]
    dt: float = 0.1
    eps1: float = 0.01
    eps2: float = 0.01
    episodes: int = 50
    seed: int = 0
    lr: float = 1e-3
    inner_steps: int = 60
    stop_norm: float = 1e-2
    batch: int = 256
    train_epochs: int = 30
    neighbourhood: int = 32
    neighbourhood_radius: float = 0.05
    dataset_max: int = 20000
    initial_scale: float = 0.25
    growth: float = 1.5
    sampled_checks: int = 4096
    precheck: bool = True
    verify: bool = True
    time_limit_s: float = 120.0
    rollback_after: int = 4
    rollback_lr_factor: float = 0.5
    jump_to_target: bool = False
    nets: NetworkConfig = field(default_factory=NetworkConfig)
    losses: LossConfig = field(default_factory=LossConfig)

    def __post_init__(self) -> None:
        n = 2 * self.vehicles
        if len(self.box_lower) != n or len(self.box_upper) != n:
            raise ValueError(f"the box needs {n} entries per bound for {self.vehicles} vehicles")
        if any(lo >= 0 or hi <= 0 for lo, hi in zip(self.box_lower, self.box_upper, strict=True)):
            raise ValueError("the box must contain the origin in its interior")
        if not 0 < self.initial_scale <= 1 or self.growth <= 1:
            raise ValueError("need 0 < initial_scale <= 1 and growth > 1")

    @property
    def state_dim(self) -> int:
        return 2 * self.vehicles

    def box(self, scale: float) -> tuple[np.ndarray, np.ndarray]:
        """The curriculum box at ``scale`` (float64 arrays (2N,))."""
        return scale * np.asarray(self.box_lower), scale * np.asarray(self.box_upper)

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (for the certificate's metadata and the resume state)."""
        return asdict(self)

    @staticmethod
    def from_dict(data: dict[str, Any]) -> TrainConfig:
        data = dict(data)
        raw_nets = data.pop("nets")
        nets = NetworkConfig(**{**raw_nets, "gains": tuple(raw_nets["gains"])})
        losses = LossConfig(**data.pop("losses"))
        data["box_lower"], data["box_upper"] = tuple(data["box_lower"]), tuple(data["box_upper"])
        return TrainConfig(**data, nets=nets, losses=losses)
