"""Typed options and outcomes of a verification (what the CLI prints with ``--json`` and the API returns)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

Condition = Literal["positivity", "decrease"]
CONDITIONS: tuple[Condition, ...] = ("positivity", "decrease")
Mode = Literal["prove", "worst"]
BoundsMethod = Literal["ibp", "symbolic", "lp"]


class Status(StrEnum):
    """``verified``: proven max <= tolerance; ``violated``: a float64-checked point with violation > 0;
    ``unknown``: neither (time limit, or a solver point that did not survive the re-check)."""

    VERIFIED = "verified"
    VIOLATED = "violated"
    UNKNOWN = "unknown"


class ProvenClaim(BaseModel):
    """What a ``verified`` answer proves, exactly (issue 15; derivation in docs/verifier.md).

    ``slack`` (V's units, >= 0): the solver-proven bound on the violation, i.e. ``eps1 ||x||_1 - V(x) <=
    slack`` (positivity) or ``V(f(x)) - (1 - eps2) V(x) <= slack`` (decrease) for every x in the region.
    ``eps``: where positive homogeneity turns the slack into a rate, the eps1 (positivity) or eps2
    (decrease) the claim is proven with on the whole region (the certificate's value when ``slack`` is 0,
    else lower by a soundly rounded ``delta``); None when only the additive form is proven.
    """

    model_config = ConfigDict(extra="forbid")
    statement: str
    eps: float | None = None
    delta: float | None = Field(None, description="the certificate's eps minus `eps` (rounded up)")
    slack: float = 0.0
    as_stated: bool = Field(description="the certificate's claim itself is proven (slack 0)")
    hole_scale: float | None = Field(None, description="decrease: the closed loop is positively homogeneous "
                                                       "on hole_scale * region (what the rate relies on)")


class ConditionResult(BaseModel):
    """The outcome for one condition.  Violations are in the units of V (see ``Certificate``)."""

    model_config = ConfigDict(extra="forbid")
    status: Status
    max_violation: float | None = Field(
        None, description="float64 re-evaluated objective at `counterexample` (> 0 means violated)"
    )
    upper_bound: float | None = Field(None, description="solver-proven upper bound on the maximum violation")
    counterexample: list[float] | None = Field(None, description="the worst (or first, in prove mode) point")
    solve_time_s: float = Field(description="wall-clock seconds for this condition (bounds + MILPs)")
    mode: Mode
    tolerance: float = Field(
        description="verified means: proven max violation <= tolerance (V's units: VerifyOptions.tolerance * scale)"
    )
    scale: float = Field(1.0, description="V's scale on the region (a power of two): the unit of the tolerance")
    proven: ProvenClaim | None = Field(None, description="the claim actually proven (verified only)")
    binaries: int = Field(0, description="binary variables over all MILPs solved for this condition")
    nodes: int = Field(0, description="branch-and-bound nodes over all MILPs")
    subproblems: int = Field(1, description="MILPs solved (1 for the whole box)")
    bounds: BoundsMethod = "ibp"
    message: str = ""


class RegionOfAttraction(BaseModel):
    """``{x : V(x) <= rho}``, rho = min of V on the box boundary (a lower bound proven by MILP)."""

    model_config = ConfigDict(extra="forbid")
    rho: float
    box_fraction: float = Field(description="Monte-Carlo estimate of the box volume fraction in the set")
    claim: str


class VerificationReport(BaseModel):
    """``verified`` is true only when every requested condition is ``verified``."""

    model_config = ConfigDict(extra="forbid")
    verified: bool
    conditions: dict[str, ConditionResult]
    region_of_attraction: RegionOfAttraction | None = None
    solver: str = "highs"

    @property
    def exit_code(self) -> int:
        """CLI exit code: 0 verified, 1 some condition violated, 3 otherwise (unknown)."""
        if self.verified:
            return 0
        if any(r.status is Status.VIOLATED for r in self.conditions.values()):
            return 1
        return 3


@dataclass(frozen=True)
class Progress:
    """A progress report during a solve: the best proven bound and best violation found so far."""

    condition: Condition
    elapsed_s: float
    best_bound: float | None
    best_violation: float | None
    nodes: int


ProgressCallback = Callable[[Progress], None]


@dataclass(frozen=True)
class VerifyOptions:
    """How to verify.

    ``mode``: ``prove`` stops at a proof or at the first counterexample (cutoff + target);
    ``worst`` returns the exact worst-case counterexample.  ``time_limit_s`` bounds each condition
    (None: no limit).  ``tolerance``: verified means the proven max violation is <= this, relative to
    V's scale on the region (``verifier.scaling``: the MILPs are solved in units where V is about 1).
    ``attack_time_s``: seconds of attack before the MILPs (``verifier.attack``: sampling and projected
    gradient on the float64 forward pass, then in worst mode exact MILPs on neighbourhoods of the best
    point; prove mode runs one round of sampling only), at most a quarter of ``time_limit_s``; 0: off.
    ``bounds``: pre-activation bounds, ``ibp`` (interval), ``symbolic`` (intervals on the MILP's affine
    expressions, successor state through A x + B u) or ``lp`` (symbolic, then LP tightening of the neurons
    still unstable).  ``use_cutoff``: False gives the plain maximisation (the benchmarks' naive baseline).
    ``reduce_binaries``: exact reductions of the binaries (a binary-free convex last layer of V where the
    objective's sign allows it, shared phase binaries between parallel or mirrored neurons); False gives
    one binary per unstable neuron, the paper's encoding.  ``ray_address``: solve the sub-problems as
    tasks on this Ray cluster ("local" starts one in-process) instead of in local threads.
    ``split``: ``none`` solves the whole box; ``faces`` the box faces / slabs around a homogeneous hole
    when the premises hold (else the whole box); ``auto`` (default) races both, whole box in one thread and
    faces in the others, and takes the first conclusive answer (faces only when ``workers`` is 1).
    ``workers``: sub-problems solved in parallel threads (HiGHS releases the GIL); 0 means one per CPU
    core, 1 sequential.  ``leaf_time_s`` (None: off, the default;
    measured on the N=3 closed-form case: 1 s leaves took 470 s against 32 s unsplit): a sub-box whose
    MILP is not done after this many seconds is halved along its most influential coordinate (input-space
    branch and bound) and its halves solved instead, up to ``max_split_depth`` halvings.
    """

    conditions: tuple[Condition, ...] = CONDITIONS
    mode: Mode = "prove"
    time_limit_s: float | None = None
    tolerance: float = 1e-6
    attack_time_s: float = 4.0
    bounds: BoundsMethod = "lp"
    use_cutoff: bool = True
    split: Literal["none", "faces", "auto"] = "auto"
    workers: int = 0
    leaf_time_s: float | None = None
    reduce_binaries: bool = True
    ray_address: str | None = None
    max_split_depth: int = 10
    threads: int = 1
    progress: ProgressCallback | None = None
