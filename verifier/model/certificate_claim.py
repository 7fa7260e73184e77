"""The certificate's opt-in ``claim`` field: the sublevel-set claim and its optional ultimate bound.

Imported by ``verifier.model.certificate`` (which re-exports both models); one source of truth for the format.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field, model_validator

from verifier.model.certificate_systems import STRICT


class UltimateBound(BaseModel):
    """The optional ultimate bound of the robust claim (issue 30): V decreases at ``rate`` under every admissible
    disturbance wherever ``level <= V(x) <= rho``.

    Claimed: ``V(f(x, d)) <= (1 - rate) V(x)`` for every x in the region with ``level <= V(x) <= rho`` and every
    admissible d (``verifier.claims.robust``, condition ``robust_decrease``).  With the robust claim's invariance
    of ``S = {V <= rho}`` this makes ``U = {x in region : V(x) <= rho_u}`` robustly invariant, where ``rho_u`` is
    the most V reaches one step after ``{V <= level}`` (at least ``level``), and every trajectory from S enters U
    within ``ln(rho_u / rho) / ln(1 - rate)`` steps: the report gives U's spacing errors in metres and the time
    (``verifier.claims.guarantee``).  ``level`` is in V's units (it scales with V), like ``rho``."""

    model_config = STRICT
    level: float = Field(gt=0.0, description="the inner level, in V's units: below rho")
    rate: float = Field(gt=0.0, lt=1.0, description="the decrease rate claimed on level <= V <= rho under every "
                                                     "admissible disturbance: V(f(x, d)) <= (1 - rate) V(x)")


class SublevelClaim(BaseModel):
    """The opt-in sublevel-set claim (issue 22): the conditions are claimed on ``{x in region : V(x) <= rho}``.

    With it the certificate claims positivity ``V(x) >= eps1 ||x||_1`` on the whole region, and, for every x in
    the region with ``V(x) <= rho``, the decrease ``V(f(x)) <= (1 - eps2) V(x)`` and ``f(x)`` in the region.
    Then ``{x in region : V(x) <= rho}`` is forward invariant and every trajectory from it converges to 0.
    ``rho`` is in V's units (it scales with V).  Absent: the box claim (both conditions on the whole region).
    ``ultimate``: optional, for a disturbed platoon only (``UltimateBound``).
    """

    model_config = STRICT
    kind: Literal["sublevel"]
    rho: float = Field(gt=0.0, description="the level, in V's units: the claim holds on {x in region : V(x) <= rho}")
    ultimate: UltimateBound | None = Field(
        None, description="optional, with a disturbance: the decrease under every admissible disturbance on "
                          "ultimate.level <= V <= rho, which bounds every trajectory ultimately (issue 30)")

    @model_validator(mode="after")
    def _level_below_rho(self) -> SublevelClaim:
        if self.ultimate is not None and not self.ultimate.level < self.rho:
            raise ValueError(f"claim.ultimate.level = {self.ultimate.level:g} must be below claim.rho = {self.rho:g}")
        return self
