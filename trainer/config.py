"""Typed options of a training run (frozen dataclasses; ``trainer.cli.main`` derives its flags from them).

Each field carries its help text in ``metadata["help"]`` and is its own single default: the CLI, the
``--config FILE`` (TOML) reader and the docs all read them from here.  Optional ``metadata`` keys:
``flag`` (the CLI spelling when it is not ``--field-name``), ``aliases`` (older spellings kept so the
committed checkpoints' commands still run), ``group`` (the ``--help`` section), ``metavar``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, Literal

import numpy as np

from trainer.learning.guide_config import GuideConfig
from trainer.model.linear_plant import LinearPlant

InitKind = Literal["linear", "random"]
LyapunovForm = Literal["l1", "mlp", "separable"]
VerifierMode = Literal["worst", "prove"]
StorageKind = Literal["modal", "impulse"]

TOKEN_ENV = "LYAPCERT_API_TOKEN"
"""The service's bearer token variable (the service reads the same name)."""
TOKEN_ENV_DEPRECATED = "LYAPCERT_TOKEN"
"""The trainer's older name for it, still read when ``TOKEN_ENV`` is unset (deprecated)."""


def opt(default: Any, help: str, *, secret: bool = False, **meta: Any) -> Any:
    """A dataclass field with its default and its CLI metadata (``help``, ``flag``, ``aliases``, ``group``,
    ``metavar``, ``shown``: the default as ``--help`` shows it); ``secret``: left out of the repr."""
    return field(default=default, repr=not secret, metadata={"help": help, **meta})


def paper_box(vehicles: int) -> tuple[list[float], list[float]]:
    """The paper's final box: spacing and velocity errors up to 2 (m, m/s), the leader's velocity error up to 5."""
    upper = [2.0, 5.0] + [2.0, 2.0] * (vehicles - 1)
    return [-u for u in upper], upper


def uniform_box(vehicles: int, half_width: float) -> tuple[list[float], list[float]]:
    """``[-half_width, half_width]^(2N)``."""
    return [-half_width] * (2 * vehicles), [half_width] * (2 * vehicles)


@dataclass(frozen=True)
class NetworkConfig:
    """Architecture and start: two hidden layers each, leaky ReLU; V never has biases (see the help texts)."""

    hidden: int = opt(8, "controller neurons per hidden layer (two hidden layers)")
    lyapunov_hidden: int | None = opt(
        None, "V's neurons per hidden layer (the l1 form needs 4N)", shown="--hidden, at least 4N for l1"
    )
    lyapunov_form: LyapunovForm = opt(
        "l1",
        "l1: V = ||T x||_1 with T trained (tied weights, needs 4N neurons); mlp: a free network; "
        "separable: V = sum_i c_i W(x_i) with a supply h, proven by pair MILPs (trainer.forms.separable_form)",
    )
    negative_slope: float = opt(0.1, "leaky-ReLU slope of both networks")
    controller_bias: bool = opt(False, "a biased controller (off: bias-free, positively homogeneous below the clamp)")
    mirrored_controller: bool = opt(
        False, "controller hidden neurons in exact mirrored pairs (bias-free; one verifier binary per pair)"
    )
    u_max: float = opt(3.0, "the controller's clamp |u| <= u_max [m/s^2]")
    init: InitKind = opt("linear", "linear: start from u = k^T x_i and V = ||T x||_1; random: PyTorch's init")
    gains: tuple[float, float] = opt(
        (1.0, 2.0),
        "the linear start's gains k = (k1 [1/s^2], k2 [1/s]): u = k1 e_p + k2 e_v",
        flag="--init-gains",
        aliases=("--gains",),
        metavar="K",
    )
    contraction_target: float = opt(0.95, "the l1-norm start's target ||T M T^-1||_1 (smaller: more ill-conditioned T)")
    init_controller: str | None = opt(
        None,
        "start pi from the controller of this lyapcert/v1 file (same architecture and clamp; V still starts "
        "from --init-gains)",
        metavar="FILE",
    )
    init_noise: float = opt(0.0, "relative noise on the linear start")


@dataclass(frozen=True)
class LossConfig:
    """Weights and margins of L_V (paper eq. 8) and L_pi (eq. 9); positivity is trained at ``eps1 *
    pos_margin`` and decrease at ``eps2 + dec_margin`` (larger than the certified margins)."""

    lambda1: float = opt(1.0, "weight of the positivity hinge in L_V")
    lambda2: float = opt(10.0, "weight of the decrease hinge in L_V")
    pos_margin: float = opt(2.0, "positivity trained at eps1 * this")
    dec_margin: float = opt(0.02, "decrease trained at eps2 + this")
    guide_weight: float = opt(0.05, "weight of the guide loss L_pi against L_V")
    horizon: int = opt(10, "L_pi's horizon in steps of dt")
    safe_distance: float = opt(0.25, "L_safe's safety distance [m]")
    desired_distance: float = opt(0.75, "the desired gap [m] (spacing error 0)")
    w_safe: float = opt(10.0, "weight of L_safe in L_pi")
    w_accel: float = opt(0.01, "weight of u^2 in L_comf")
    w_jerk: float = opt(0.1, "weight of (u(k) - u(k-1))^2 in L_comf")
    w_stab: float = opt(1.0, "weight of L_stab (error growth) in L_pi")
    clamp_weight: float = opt(1.0, "weight of L_clamp: keep the clamp inactive on the target box (0: off)")
    clamp_headroom: float = opt(0.05, "L_clamp penalises |net(x_i)| above (1 - this) u_max")
    weight_decay: float = opt(1e-6, "Adam's weight decay on both networks")
    start_set_target: float = opt(0.0, "grow the start set s* towards this fraction of the box (issue 22): "
                                       "V on this times the box pushed below V on the box's boundary (0: off)")
    start_set_weight: float = opt(1.0, "weight of the start-set loss (with --start-set-target)")
    robust_weight: float = opt(10.0, "weight of the robust-invariance loss (with --leader-accel-max; "
                                     "trainer.learning.robust_claim)")
    robust_margin: float = opt(0.01, "the robust-invariance loss trains this far inside the level and the box")


@dataclass(frozen=True)
class SeparableConfig:
    """The separable form (``--lyapunov-form separable``, ``trainer.forms.separable_form``): W has
    ``lyapunov_hidden`` neurons per hidden layer, the supply h ``supply_hidden``."""

    decay: float = opt(0.5, "the decay q trained for: the followers' pair conditions at c_{i+1} = q c_i")
    lead_decay: float | None = opt(
        None, "the decay of vehicles 1 and 2 (their boxes differ on the paper box)",
        shown="--decay",
    )
    supply_hidden: int = opt(8, "the supply network h's neurons per hidden layer (at least 4 for the start)")
    pair_margin: float = opt(0.002, "the pair conditions are trained at this margin times ||(y, z)||_1")
    w_modes: tuple[float, float] = opt(
        (1.0, 2.0), "the start's W = ||diag(w) T z||_1 in the closed loop's modal coordinates", metavar="W"
    )
    h_modes: tuple[float, float] = opt((0.01, 1.8), "the start's h = ||diag(h) T z||_1", metavar="H")
    storage: StorageKind = opt(
        "modal",
        "the start's W and h: modal (weighted l1 norms in the modal coordinates, --w-modes/--h-modes) or "
        "impulse (built from the linear start's impulse response, trainer.impulse_storage: the pair "
        "conditions hold up to the string-stability ceiling q*; needs --lyapunov-hidden >= 2 (M + 2))",
    )
    impulse_terms: int = opt(10, "--storage impulse: M, the impulse-response terms summed exactly in W")
    weight_margin: float = opt(0.02, "the certificate's weights c_{i+1} = (1 - this) Q_i c_i (Q_i certified)")
    train_controller: bool = opt(
        True, "train pi too (off: only W and h; measured: training pi on the pair loss alone made the paper-100 "
        "platoon collide)"
    )


@dataclass(frozen=True)
class OracleConfig:
    """How the trainer reaches the verifier.  ``token`` is never written to disk (not in ``as_dict``):
    on ``--resume`` it comes again from ``--token`` or the environment."""

    verifier_url: str | None = opt(
        None, "the service, e.g. http://127.0.0.1:8000", metavar="URL", shown="the in-process verifier"
    )
    mode: VerifierMode = opt(
        "worst",
        "worst: the worst-case counterexamples (the paper); prove: stop at the first counterexample "
        "(much faster on violated networks)",
    )
    time_limit_s: float = opt(120.0, "verifier seconds per condition", aliases=("--time-limit",))
    workers: int = opt(1, "in-process verifier: sub-problems solved in parallel")
    retries: int = opt(4, "HTTP retries per call (exponential back-off)")
    outage_wait_s: float = opt(
        600.0,
        "how long an episode waits for an unavailable service, asking again with back-off (5 s doubling to "
        "60 s), before the run pauses (state saved; --resume continues; 0: pause at once)",
    )
    token: str | None = opt(
        None,
        "the service's bearer token (never written to disk)",
        secret=True,
        shown=f"${TOKEN_ENV}, or the deprecated ${TOKEN_ENV_DEPRECATED}",
    )


@dataclass(frozen=True)
class TrainConfig:
    """A training run: Algorithm 1 with a box curriculum.

    ``box_lower``/``box_upper``: the target box (2N,) in (m, m/s) per vehicle; the first curriculum box is
    ``initial_scale`` of it, grown by ``growth`` after each certified episode.  ``verify`` False trains
    without the verifier (nothing is claimed); ``oracle`` says how the verifier is reached.
    """

    vehicles: int
    box_lower: tuple[float, ...]
    box_upper: tuple[float, ...]
    dt: float = opt(0.1, "sampling time [s]", group="claim")
    eps1: float = opt(0.01, "certified positivity margin: V(x) >= eps1 ||x||_1", group="claim")
    eps2: float = opt(0.01, "certified decrease margin: V(f(x)) <= (1 - eps2) V(x)", group="claim")
    leader_accel_max: float = opt(
        0.0, "the leader's acceleration bound a_max [m/s^2]: train and certify S = {x in box : V(x) <= rho} "
        "robustly invariant for every |a_0| <= a_max (the sublevel claim; trainer.learning.robust_claim; 0: the box "
            "claim, "
        "the leader at constant speed)", group="claim")
    robust_level_fraction: float = opt(
        0.95, "with --leader-accel-max: the certificate's level rho is this times the smallest V on the box's "
        "faces (sampled)", group="claim")
    episodes: int = opt(50, "most outer iterations (with --resume: as saved unless given)", group="training")
    seed: int = opt(0, "torch and numpy seeds", group="training")
    lr: float = opt(1e-3, "Adam's learning rate", group="training")
    inner_steps: int = opt(60, "most simulation (optimiser) steps per episode", group="training")
    stop_norm: float = opt(
        1e-2, "the inner loop stops once ||x||_1 < this * the box's largest half-width", group="training"
    )
    batch: int = opt(256, "minibatch size", group="training")
    train_epochs: int = opt(30, "epochs of train(D) after a failed verification", group="training")
    neighbourhood: int = opt(32, "points added to D around each counterexample", group="training")
    neighbourhood_radius: float = opt(
        0.05, "the neighbourhood's half-width, a fraction of the box's width", group="training"
    )
    dataset_max: int = opt(20000, "the most points kept in D (oldest dropped first)", group="training")
    sampled_checks: int = opt(4096, "points of the sampled float64 pre-check", group="training")
    precheck: bool = opt(
        True, "the sampled check first: skip the verifier when it finds a real violation", group="training"
    )
    initial_scale: float = opt(0.25, "first curriculum box / target box", group="curriculum")
    growth: float = opt(1.5, "box scale factor after a certificate", group="curriculum")
    jump_to_target: bool = opt(
        False, "after each certificate on a smaller box, try the same networks on the target box", group="curriculum"
    )
    rollback_after: int = opt(
        4,
        "consecutive uncertified episodes before going back to the latest verified networks (0: never)",
        group="curriculum",
    )
    rollback_lr_factor: float = opt(0.5, "learning-rate factor at a rollback (floor: lr/64)", group="curriculum")
    verify: bool = opt(
        True,
        "ask the verifier (off: guide loss and sampled checks only, nothing claimed; the separable form samples "
        "every pair, supply and positivity part in float64 and writes metadata.verified = false)",
        group="verifier",
    )
    nets: NetworkConfig = field(default_factory=NetworkConfig)
    losses: LossConfig = field(default_factory=LossConfig)
    oracle: OracleConfig = field(default_factory=OracleConfig)
    long_guide: GuideConfig = field(default_factory=GuideConfig)
    separable: SeparableConfig = field(default_factory=SeparableConfig)
    plant: LinearPlant | None = None
    """An own linear system (``--system SYSTEM.json``, ``trainer.model.linear_plant``): the controller sees the whole
    state (n,) and outputs m inputs, ``vehicles`` is 1 and ``dt`` unused; None: the platoon."""

    def __post_init__(self) -> None:
        n = self.state_dim
        if self.vehicles < 1:
            raise ValueError(f"vehicles must be at least 1, got {self.vehicles}")
        if len(self.box_lower) != n or len(self.box_upper) != n:
            where = "the system's state" if self.plant is not None else f"{self.vehicles} vehicles"
            raise ValueError(f"the box needs {n} entries per bound for {where}")
        if any(lo >= 0 or hi <= 0 for lo, hi in zip(self.box_lower, self.box_upper, strict=True)):
            raise ValueError("the box must contain the origin in its interior")
        if not 0 < self.initial_scale <= 1 or self.growth <= 1:
            raise ValueError("need 0 < initial_scale <= 1 and growth > 1")
        if not np.isfinite(self.leader_accel_max) or self.leader_accel_max < 0:
            raise ValueError(f"leader_accel_max (--leader-accel-max) must be a finite number >= 0 [m/s^2], "
                             f"got {self.leader_accel_max:g}")
        if self.leader_accel_max > 0 and (self.plant is not None or self.nets.lyapunov_form == "separable"):
            raise ValueError("leader_accel_max (--leader-accel-max) needs the platoon and the network form of V "
                             "(--lyapunov-form l1 or mlp)")
        if not 0 < self.robust_level_fraction <= 1:
            raise ValueError(f"robust_level_fraction must be in (0, 1], got {self.robust_level_fraction:g}")
        if self.nets.lyapunov_hidden is None:  # resolved once, so saved configs hold the width used
            need = {"l1": 2 * n, "separable": 4}.get(self.nets.lyapunov_form, 0)  # l1: [T; -T], T (n, n)
            if self.nets.lyapunov_form == "separable" and self.separable.storage == "impulse":
                need = 2 * (self.separable.impulse_terms + 2)
            object.__setattr__(self, "nets", replace(self.nets, lyapunov_hidden=max(self.nets.hidden, need)))

    @property
    def state_dim(self) -> int:
        """n: 2N for the platoon, the plant's state dimension for an own linear system."""
        return 2 * self.vehicles if self.plant is None else self.plant.n

    @property
    def controller_shape(self) -> tuple[int, int]:
        """The controller's (inputs, outputs): (2, 1) per vehicle for the platoon, (n, m) for a plant."""
        return (2, 1) if self.plant is None else (self.plant.n, self.plant.m)

    @property
    def lyapunov_hidden(self) -> int:
        """V's resolved width (never None after ``__post_init__``)."""
        assert self.nets.lyapunov_hidden is not None
        return self.nets.lyapunov_hidden

    def box(self, scale: float) -> tuple[np.ndarray, np.ndarray]:
        """The curriculum box at ``scale`` (float64 arrays (2N,))."""
        return scale * np.asarray(self.box_lower), scale * np.asarray(self.box_upper)

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (the certificate's metadata, the resume state); the token is left out."""
        data = asdict(self)
        data["oracle"].pop("token")
        return data

    @staticmethod
    def from_dict(data: dict[str, Any]) -> TrainConfig:
        """Inverse of ``as_dict``; also reads the layout before ``oracle`` existed (top-level
        ``time_limit_s``, no oracle settings), as in the committed checkpoints' metadata."""
        data = dict(data)
        raw = {name: dict(data.pop(name, {})) for name in SECTIONS}
        if "time_limit_s" in data:
            raw["oracle"].setdefault("time_limit_s", data.pop("time_limit_s"))
        data["box_lower"], data["box_upper"] = tuple(data["box_lower"]), tuple(data["box_upper"])
        if data.get("plant") is not None:
            data["plant"] = LinearPlant.from_dict(data["plant"])
        sections = {
            name: cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in raw[name].items()})
            for name, cls in SECTIONS.items()
        }
        return TrainConfig(**data, **sections)


SECTIONS: dict[str, type] = {
    "nets": NetworkConfig,
    "losses": LossConfig,
    "oracle": OracleConfig,
    "long_guide": GuideConfig,
    "separable": SeparableConfig,
}
"""The nested option groups of ``TrainConfig`` (attribute -> dataclass): a new group (e.g. a guide
loss's options) is one more field of ``TrainConfig`` and one entry here; its flags (``--help`` section
named after the attribute unless ``cli.GROUPS`` has a title for it), TOML table, resume and metadata
follow.  A saved configuration without the group gets its defaults."""


def option_fields(cls: type) -> list[Any]:
    """The fields of ``cls`` that are options (those with help text): (dataclasses.Field, ...)."""
    return [f for f in fields(cls) if "help" in f.metadata]
