"""The certificate document, format ``lyapcert/v1``: the one source of truth for the weights format.

A certificate states a claim: a closed-loop discrete-time system, a Lyapunov function V, a controller
network pi (with an output clamp), a box region and the margins ``eps1``/``eps2``.  The claim is

* positivity: ``V(x) >= eps1 * ||x||_1`` for every x in the region, and
* decrease:   ``V(f(x)) <= (1 - eps2) * V(x)`` for every x in the region,

with ``f(x) = A x + B u(x)`` (paper eq. 5 for the platoon).  V is one of two kinds: a network
``R^n -> R`` (``kind`` absent or ``"network"``, the default), or, for a platoon, a separable
``V(x) = sum_i c_i W(x_i)`` (``kind: "separable"``) with a shared per-vehicle network W, positive weights
``c_1..c_N`` and a supply network h, the witness of the compositional proof
(``verifier.strategies.compositional.milps``).
These models are imported by the verifier, the API and the trainer alike.  Reading and writing them, the
published JSON Schema and the errors that name the field are in ``verifier.model.certificate_io``; the limits on
their numbers, which the validators here check, in ``verifier.model.certificate_limits``; the systems (platoon,
linear) in ``verifier.model.certificate_systems``.

Layout conventions (PyTorch's): a layer's ``weight`` is ``[out][in]``; a missing or null ``bias`` is zero;
a network applies its activation after every layer but the last.
"""

from __future__ import annotations

import json
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, Discriminator, Field, Tag, field_validator, model_validator

from verifier.model.certificate_claim import SublevelClaim as SublevelClaim
from verifier.model.certificate_claim import UltimateBound as UltimateBound
from verifier.model.certificate_limits import MAX_METADATA_DEPTH, interval_error, json_depth, magnitude_error
from verifier.model.certificate_systems import STRICT as _STRICT
from verifier.model.certificate_systems import LinearSystem as LinearSystem
from verifier.model.certificate_systems import PlatoonSystem as PlatoonSystem
from verifier.model.certificate_systems import System as System
from verifier.model.joint_polytope import JointPolytope
from verifier.model.vehicle_polytopes import VehiclePolytopes

FORMAT = "lyapcert/v1"


class Activation(BaseModel):
    """Leaky ReLU ``sigma(z) = max(negative_slope * z, z)``; ``negative_slope = 0`` (or kind relu) is ReLU."""

    model_config = _STRICT
    kind: Literal["leaky_relu", "relu"] = "leaky_relu"
    negative_slope: float = Field(0.0, ge=0.0, lt=1.0)

    @property
    def slope(self) -> float:
        """The slope on the negative half-line (0 for ``relu``)."""
        return 0.0 if self.kind == "relu" else self.negative_slope


class Layer(BaseModel):
    """An affine layer ``z = weight @ y + bias``; ``weight`` is ``[out][in]``."""

    model_config = _STRICT
    weight: list[list[float]] = Field(min_length=1)
    bias: list[float] | None = None

    @model_validator(mode="after")
    def _rectangular(self) -> Layer:
        width = len(self.weight[0])
        if width == 0:
            raise ValueError("weight: rows must not be empty")
        for i, row in enumerate(self.weight):
            if len(row) != width:
                raise ValueError(f"weight: row {i} has {len(row)} entries, row 0 has {width}")
        if self.bias is not None and len(self.bias) != len(self.weight):
            raise ValueError(f"bias: has {len(self.bias)} entries, weight has {len(self.weight)} rows")
        return self

    @property
    def in_features(self) -> int:
        return len(self.weight[0])

    @property
    def out_features(self) -> int:
        return len(self.weight)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """``(W, b)`` as float64 arrays of shapes ``(out, in)`` and ``(out,)`` (zero bias if null)."""
        W = np.asarray(self.weight, dtype=np.float64)
        b = np.zeros(W.shape[0]) if self.bias is None else np.asarray(self.bias, dtype=np.float64)
        return W, b


def _check_chain(layers: list[Layer]) -> None:
    """Each layer's input width is the previous layer's output width (raises ``ValueError``)."""
    for k in range(1, len(layers)):
        prev, cur = layers[k - 1], layers[k]
        if cur.in_features != prev.out_features:
            raise ValueError(
                f"layers[{k}].weight: has {cur.in_features} columns, layers[{k - 1}] has {prev.out_features} outputs"
            )


class Network(BaseModel):
    """A feed-forward network: activation after every layer but the last."""

    model_config = _STRICT
    activation: Activation = Field(default_factory=Activation)
    layers: list[Layer] = Field(min_length=1)

    @model_validator(mode="after")
    def _chained(self) -> Network:
        _check_chain(self.layers)
        return self

    @property
    def in_features(self) -> int:
        return self.layers[0].in_features

    @property
    def out_features(self) -> int:
        return self.layers[-1].out_features

    @property
    def has_bias(self) -> bool:
        """True when some layer has a non-zero bias."""
        return any(lay.bias is not None and any(v != 0.0 for v in lay.bias) for lay in self.layers)

    def arrays(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The layers as float64 ``(W, b)`` pairs."""
        return [lay.arrays() for lay in self.layers]


class OutputBounds(BaseModel):
    """Elementwise clamp of the controller's output to ``[lower, upper]`` (m/s^2 for the platoon)."""

    model_config = _STRICT
    lower: list[float] = Field(min_length=1)
    upper: list[float] = Field(min_length=1)

    @model_validator(mode="after")
    def _ordered(self) -> OutputBounds:
        if len(self.lower) != len(self.upper):
            raise ValueError(f"lower has {len(self.lower)} entries, upper has {len(self.upper)}")
        for i, (lo, hi) in enumerate(zip(self.lower, self.upper, strict=True)):
            if lo > hi:
                raise ValueError(f"lower[{i}] = {lo} exceeds upper[{i}] = {hi}")
        return self


class ControllerNetwork(Network):
    """The controller: ``clamp(net(x), output_bounds.lower, output_bounds.upper)`` (no clamp if null)."""

    output_bounds: OutputBounds | None = None


class SeparableLyapunov(BaseModel):
    """``V(x) = sum_i c_i W(x_i)`` for an N-vehicle platoon, x_i = x[2i:2i+2] (paper eq. 5's ordering).

    ``activation``/``layers``: W, a bias-free scalar network ``R^2 -> R`` shared by all vehicles;
    ``weights``: ``c_1..c_N > 0`` (one per vehicle, leader's follower first); ``supply``: h, a bias-free
    scalar network ``R^2 -> R`` that the proof needs to be >= 0 on every vehicle's box.  The decay ratios
    ``q_i = c_{i+1} / c_i`` (``q_N = 0``) enter the pair conditions of ``verifier.strategies.compositional.milps``.
    """

    model_config = _STRICT
    kind: Literal["separable"]
    activation: Activation = Field(default_factory=Activation)
    layers: list[Layer] = Field(min_length=1)
    weights: list[float] = Field(min_length=1, description="c_1..c_N, all > 0")
    supply: Network

    @model_validator(mode="after")
    def _shapes(self) -> SeparableLyapunov:
        _check_chain(self.layers)
        for name, net in (("layers", self.network), ("supply.layers", self.supply)):
            if net.in_features != 2:
                raise ValueError(f"{name}[0].weight: expected 2 columns (one vehicle's error state), "
                                 f"got {net.in_features}")
            if net.out_features != 1:
                raise ValueError(f"{name}[-1].weight: expected 1 row (a scalar), got {net.out_features}")
            if net.has_bias:
                raise ValueError(f"{name}: must be bias-free (every bias null or zero)")
        for i, c in enumerate(self.weights):
            if not c > 0.0:
                raise ValueError(f"weights[{i}]: must be > 0, got {c}")
        return self

    @property
    def network(self) -> Network:
        """W as an ordinary network (validates the layer chain)."""
        return Network(activation=self.activation, layers=self.layers)

    @property
    def in_features(self) -> int:
        return 2 * len(self.weights)

    @property
    def out_features(self) -> int:
        return 1

    @property
    def has_bias(self) -> bool:
        return False


def _lyapunov_kind(value: Any) -> str:
    """The tag of a ``lyapunov`` value: ``kind`` when given, else the monolithic network."""
    if isinstance(value, dict):
        kind = value.get("kind", "network")
        return kind if isinstance(kind, str) else "network"
    return "separable" if isinstance(value, SeparableLyapunov) else "network"


Lyapunov = Annotated[
    Annotated[Network, Tag("network")] | Annotated[SeparableLyapunov, Tag("separable")],
    Discriminator(_lyapunov_kind),
]


class Region(BaseModel):
    """The box ``{x : lower <= x <= upper}`` on which both conditions are claimed."""

    model_config = _STRICT
    lower: list[float] = Field(min_length=1)
    upper: list[float] = Field(min_length=1)

    @model_validator(mode="after")
    def _nonempty(self) -> Region:
        if len(self.lower) != len(self.upper):
            raise ValueError(f"lower has {len(self.lower)} entries, upper has {len(self.upper)}")
        for i, (lo, hi) in enumerate(zip(self.lower, self.upper, strict=True)):
            if not lo < hi:
                raise ValueError(f"lower[{i}] = {lo} must be below upper[{i}] = {hi} (empty or flat box)")
        return self

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(self.lower, dtype=np.float64), np.asarray(self.upper, dtype=np.float64)


class Certificate(BaseModel):
    """A ``lyapcert/v1`` claim: the closed loop is exponentially stable on ``region`` (see module doc)."""

    model_config = _STRICT
    format: Literal["lyapcert/v1"] = FORMAT
    system: System
    lyapunov: Lyapunov
    controller: ControllerNetwork
    region: Region
    eps1: float = Field(ge=0.0, description="positivity margin: V(x) >= eps1 ||x||_1 (paper eq. 7a)")
    eps2: float = Field(ge=0.0, lt=1.0, description="decrease rate: V(f(x)) <= (1 - eps2) V(x) (paper eq. 7b)")
    claim: SublevelClaim | None = Field(
        None, description="optional: the sublevel-set claim {kind: sublevel, rho}; absent: the box claim"
    )
    robust_set: Annotated[VehiclePolytopes | JointPolytope, Field(discriminator="kind")] | None = Field(
        None, description="optional (platoon, box claim): a set P that verify proves invariant for every leader with "
        "|a_0| <= system.leader_accel_max: kind vehicle_polytopes, one polygon per vehicle (the product set, "
        "verifier.claims.robust_set), or kind polytope, one polytope over the whole state "
        "(verifier.claims.robust_polytope)"
    )
    metadata: dict[str, Any] | None = Field(
        None, description="Free-form provenance (training command, seed, history); ignored by the verifier."
    )

    @field_validator("metadata")
    @classmethod
    def _metadata_json(cls, v: dict[str, Any] | None) -> dict[str, Any] | None:
        if v is not None:
            if json_depth(v) > MAX_METADATA_DEPTH:
                raise ValueError(f"nested deeper than {MAX_METADATA_DEPTH} levels")
            try:
                json.dumps(v, allow_nan=False)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"must be plain JSON without NaN/inf ({exc})") from None
        return v

    @model_validator(mode="before")
    @classmethod
    def _default_kind(cls, data: Any) -> Any:
        """``lyapunov.kind: "network"`` is the default kind spelt out: the network model has no field."""
        if isinstance(data, dict) and isinstance(data.get("lyapunov"), dict):
            lyap = data["lyapunov"]
            if lyap.get("kind") == "network":
                data = {**data, "lyapunov": {k: v for k, v in lyap.items() if k != "kind"}}
        return data

    @model_validator(mode="after")
    def _dimensions(self) -> Certificate:
        n = self.state_dim
        if isinstance(self.lyapunov, SeparableLyapunov):
            if not isinstance(self.system, PlatoonSystem):
                raise ValueError("lyapunov.kind: separable needs a platoon system (one W per vehicle)")
            if len(self.lyapunov.weights) != self.system.vehicles:
                raise ValueError(f"lyapunov.weights: expected {self.system.vehicles} entries (one per "
                                 f"vehicle), got {len(self.lyapunov.weights)}")
        separable = isinstance(self.lyapunov, SeparableLyapunov)
        if separable and isinstance(self.system, PlatoonSystem) and self.system.velocity_disturbance_max:
            raise ValueError("system.velocity_disturbance_max: a separable V's compositional proof takes the leader's "
                             "acceleration only (leader_accel_max); expand V for the monolithic sublevel claim")
        if self.robust_set is not None:
            self._robust_set_fits()
        if (isinstance(self.system, PlatoonSystem) and self.system.disturbed and self.claim is None
                and not separable and self.robust_set is None):  # separable: the robust claim on {V <= rho}
            field = "leader_accel_max" if self.system.leader_accel_max else "velocity_disturbance_max"
            raise ValueError(f"system.{field}: a disturbed platoon needs the sublevel claim "
                             "(claim: {kind: sublevel, rho}): no box claim holds near 0 under a disturbance")
        if self.claim is not None and self.claim.ultimate is not None and not (
                isinstance(self.system, PlatoonSystem) and self.system.disturbed):
            raise ValueError("claim.ultimate: an ultimate bound needs a disturbed platoon (system.leader_accel_max "
                             "or velocity_disturbance_max above 0): without a disturbance V converges to 0")
        if self.claim is not None and isinstance(self.lyapunov, SeparableLyapunov):
            raise ValueError("claim: the sublevel claim needs lyapunov kind network (expand a separable V first)")
        if isinstance(self.system, PlatoonSystem):
            ctrl_in, ctrl_out, what = 2, 1, "2 (each vehicle's own error state)"
            outputs = "rows = 1 (one acceleration per vehicle)"
        else:
            ctrl_in, ctrl_out, what = n, len(self.system.B[0]), f"{n} (the state dimension)"
            outputs = f"rows = {ctrl_out} (system.B has {ctrl_out} column{'s' if ctrl_out > 1 else ''}, one per input)"
        checks = [
            (len(self.region.lower), n, "region.lower", f"the state dimension {n}"),
            (self.lyapunov.in_features, n, "lyapunov.layers[0].weight", f"columns = state dimension {n}"),
            (self.lyapunov.out_features, 1, "lyapunov.layers[-1].weight", "rows = 1 (V is scalar)"),
            (self.controller.in_features, ctrl_in, "controller.layers[0].weight", f"columns = {what}"),
            (self.controller.out_features, ctrl_out, "controller.layers[-1].weight", outputs),
        ]
        if self.controller.output_bounds is not None:
            checks.append(
                (len(self.controller.output_bounds.lower), ctrl_out, "controller.output_bounds.lower",
                 f"{ctrl_out} entries (the controller's outputs)")
            )
        for got, want, field, expected in checks:
            if got != want:
                raise ValueError(f"{field}: expected {expected}, got {got}")
        return self

    def _robust_set_fits(self) -> None:
        """``robust_set`` needs a platoon, one row of offsets per vehicle and the box claim."""
        assert self.robust_set is not None
        if not isinstance(self.system, PlatoonSystem):
            raise ValueError("robust_set: needs a platoon system (one polygon per vehicle)")
        if isinstance(self.robust_set, JointPolytope) and self.robust_set.vehicles != self.system.vehicles:
            raise ValueError(f"robust_set.facets: expected {2 * self.system.vehicles} entries per row (2 per "
                             f"vehicle), got {2 * self.robust_set.vehicles}")
        if self.robust_set.vehicles != self.system.vehicles:
            raise ValueError(f"robust_set.offsets: expected {self.system.vehicles} rows (one per vehicle), got "
                             f"{self.robust_set.vehicles}")
        if self.claim is not None:
            raise ValueError("robust_set: needs the box claim (no claim field): the nominal decrease must hold on "
                             "the whole box for trajectories kept in the product set to converge")
        if self.system.velocity_disturbance_max:
            raise ValueError("robust_set: takes the leader's acceleration only (leader_accel_max), not "
                             "velocity_disturbance_max")

    @model_validator(mode="after")
    def _magnitudes(self) -> Certificate:
        numbers: list[tuple[Any, str]] = [(self.eps1, "eps1")]
        if self.claim is not None:
            numbers.append((self.claim.rho, "claim.rho"))
            if self.claim.ultimate is not None:
                numbers.append((self.claim.ultimate.level, "claim.ultimate.level"))
        nets: list[tuple[str, Network]] = [("lyapunov", self.lyapunov), ("controller", self.controller)]
        if isinstance(self.lyapunov, SeparableLyapunov):  # W and h, each on one vehicle's state
            nets[0:1] = [("lyapunov", self.lyapunov.network), ("lyapunov.supply", self.lyapunov.supply)]
            numbers.append((self.lyapunov.weights, "lyapunov.weights"))
        for name, net in nets:
            for k, layer in enumerate(net.layers):
                numbers += [(layer.weight, f"{name}.layers[{k}].weight"), (layer.bias, f"{name}.layers[{k}].bias")]
        if isinstance(self.system, LinearSystem):
            numbers += [(self.system.A, "system.A"), (self.system.B, "system.B")]
        numbers += [(self.region.lower, "region.lower"), (self.region.upper, "region.upper")]
        if self.controller.output_bounds is not None:
            bounds = self.controller.output_bounds
            numbers += [(bounds.lower, "controller.output_bounds.lower"),
                        (bounds.upper, "controller.output_bounds.upper")]
        lower, upper = self.region.arrays()
        radius = float(np.max(np.maximum(np.abs(lower), np.abs(upper))))
        error = magnitude_error(numbers) or interval_error([(name, net.arrays()) for name, net in nets], radius)
        if error is not None:
            raise ValueError(error)
        return self

    @property
    def state_dim(self) -> int:
        """n: 2N for a platoon, the size of A for a linear system."""
        return self.system.state_dim
