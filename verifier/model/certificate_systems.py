"""The systems a ``lyapcert/v1`` certificate may declare (part of the one certificate model, re-exported by
``verifier.model.certificate``): a platoon in error coordinates, with the leader's motion and the safety data of
the robust claim (issue 30), or a linear system ``x(k+1) = A x + B pi(x)``."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

STRICT = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)
"""Every certificate model's configuration: unknown fields, NaN and infinities refused; frozen."""


class PlatoonSystem(BaseModel):
    """A predecessor-following platoon of N vehicles in error coordinates (paper eq. 5).

    State x = (x_1, ..., x_N), x_i = (p_{i-1} - p_i - d [m], v_{i-1} - v_i [m/s]); u_i = pi(x_i) [m/s^2];
    x_i(k+1) = A x_i + B (u_{i-1} - u_i) + (0, w_i), u_0 = a_0 (the leader's acceleration),
    A = [[1, dt], [0, 1]], B = [0, dt]^T.

    The robust claim (issue 30, ``verifier.claims.robust``): ``leader_accel_max`` a_max bounds the leader,
    ``|a_0(k)| <= a_max`` at every step; ``velocity_disturbance_max`` bounds ``|w_i(k)|``.  Absent (or 0):
    the leader at constant speed and no disturbance, the nominal model of every claim.  ``headway`` d and
    ``min_gap`` g: the safe set is ``p_{i-1} - p_i >= g``, i.e. spacing error ``>= g - d`` for every vehicle.
    """

    model_config = STRICT
    kind: Literal["platoon"]
    vehicles: int = Field(ge=1, le=1000)
    dt: float = Field(0.1, gt=0.0, le=10.0)
    leader_accel_max: float | None = Field(
        None, ge=0.0, le=1000.0,
        description="a_max [m/s^2]: the leader's acceleration |a_0(k)| <= a_max at every step; absent: 0 (the "
                    "leader at constant speed)")
    velocity_disturbance_max: float | None = Field(
        None, ge=0.0, le=1000.0,
        description="w_max [m/s]: every step adds w_i, |w_i| <= w_max, to every vehicle's velocity error; "
                    "absent: 0")
    headway: float | None = Field(None, gt=0.0, le=1e6, description="d [m]: the desired gap p_{i-1} - p_i at "
                                                                     "zero spacing error")
    min_gap: float | None = Field(None, ge=0.0, le=1e6, description="g [m]: the smallest safe gap (needs "
                                                                    "headway); safe: spacing error >= g - d")

    @model_validator(mode="after")
    def _gap(self) -> PlatoonSystem:
        if self.min_gap is not None:
            if self.headway is None:
                raise ValueError("min_gap: needs headway (the safe set is spacing error >= min_gap - headway)")
            if not self.min_gap < self.headway:
                raise ValueError(f"min_gap: {self.min_gap} must be below headway {self.headway} (else the "
                                 "equilibrium itself is unsafe)")
        return self

    @property
    def disturbed(self) -> bool:
        """True when the leader or a velocity disturbance is declared non-zero (the robust claim)."""
        return bool(self.leader_accel_max) or bool(self.velocity_disturbance_max)

    @property
    def state_dim(self) -> int:
        return 2 * self.vehicles


class LinearSystem(BaseModel):
    """``x(k+1) = A x + B pi(x)`` with the controller seeing the whole state."""

    model_config = STRICT
    kind: Literal["linear"]
    A: list[list[float]] = Field(min_length=1)
    B: list[list[float]] = Field(min_length=1)

    @model_validator(mode="after")
    def _shapes(self) -> LinearSystem:
        n = len(self.A)
        for i, row in enumerate(self.A):
            if len(row) != n:
                raise ValueError(f"A: must be square ({n} x {n}); row {i} has {len(row)} entries")
        if len(self.B) != n:
            raise ValueError(f"B: has {len(self.B)} rows, A has {n}")
        m = len(self.B[0])
        if m == 0:
            raise ValueError("B: rows must not be empty")
        for i, row in enumerate(self.B):
            if len(row) != m:
                raise ValueError(f"B: row {i} has {len(row)} entries, row 0 has {m}")
        return self

    @property
    def state_dim(self) -> int:
        return len(self.A)


System = Annotated[PlatoonSystem | LinearSystem, Field(discriminator="kind")]
