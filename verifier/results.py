"""Typed options and outcomes of a verification (what the CLI prints with ``--json`` and the API returns)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

Condition = Literal["positivity", "decrease"]
PartKind = Literal["pair", "supply", "positivity"]
Strategy = Literal["auto", "compositional", "monolithic"]
CONDITIONS: tuple[Condition, ...] = ("positivity", "decrease")
Mode = Literal["prove", "worst"]
BoundsMethod = Literal["ibp", "symbolic", "lp"]


class Status(StrEnum):
    """``verified``: proven max <= tolerance; ``violated``: a float64-checked point with violation > 0;
    ``unknown``: neither (time limit, or a solver point that did not survive the re-check)."""

    VERIFIED = "verified"
    VIOLATED = "violated"
    UNKNOWN = "unknown"


class PartResult(BaseModel):
    """One small MILP of a compositional proof (``verifier.compositional``), in the units of W.

    ``kind``: ``pair`` (``g(y, z) - h(y) + q h(z) <= 0`` for the vehicles listed), ``supply`` (``h(z) >= 0``,
    value ``-h(z)``) or ``positivity`` (``(eps1 / c) ||z||_1 - W(z) <= 0``).  ``worst_y`` is the
    predecessor's error state (None for vehicle 1, whose predecessor is the leader), ``worst_z`` the
    vehicle's; both are (spacing error [m], speed error [m/s]).
    """

    model_config = ConfigDict(extra="forbid")
    name: str
    kind: PartKind
    vehicles: list[int] = Field(description="the vehicles (1-based) this MILP covers")
    status: Status
    q: float | None = Field(None, description="the decay ratio the pair condition is proven with")
    worst_value: float | None = Field(None, description="float64 re-evaluated value at the worst point")
    upper_bound: float | None = Field(None, description="solver-proven upper bound on the value")
    worst_y: list[float] | None = None
    worst_z: list[float] | None = None
    tolerance: float = Field(description="this part holds when its proven upper bound is <= tolerance")
    binaries: int = 0
    nodes: int = 0
    solve_time_s: float = 0.0
    message: str = ""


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
    tolerance: float = Field(description="verified means: proven max violation <= tolerance")
    binaries: int = Field(0, description="binary variables over all MILPs solved for this condition")
    nodes: int = Field(0, description="branch-and-bound nodes over all MILPs")
    subproblems: int = Field(1, description="MILPs solved (1 for the whole box)")
    bounds: BoundsMethod = "ibp"
    message: str = ""
    parts: list[PartResult] | None = Field(
        None, description="compositional proofs: the small MILPs the condition follows from"
    )


class RegionOfAttraction(BaseModel):
    """``{x : V(x) <= rho}``, rho = min of V on the box boundary (a lower bound proven by MILP)."""

    model_config = ConfigDict(extra="forbid")
    rho: float
    box_fraction: float = Field(description="Monte-Carlo estimate of the box volume fraction in the set")
    claim: str
    decay_q: float | None = Field(
        None, description="separable V: max c_{i+1} / c_i, the decay the pair conditions are proven with"
    )
    vehicle_levels: list[float] | None = Field(
        None, description="separable V: rho / c_i, the level of W(x_i) vehicle i may start at, others at rest"
    )


class VerificationReport(BaseModel):
    """``verified`` is true only when every requested condition is ``verified``."""

    model_config = ConfigDict(extra="forbid")
    verified: bool
    conditions: dict[str, ConditionResult]
    region_of_attraction: RegionOfAttraction | None = None
    solver: str = "highs"
    strategy: Literal["monolithic", "compositional"] = "monolithic"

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
    (None: no limit).  ``tolerance``: verified means the proven max violation is <= this.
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
    ``strategy``: ``compositional`` proves a separable V by its pair MILPs (``verifier.compositional``),
    ``monolithic`` expands it into one network and solves today's MILPs; ``auto`` (default) picks
    compositional for a separable V and monolithic for a network.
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
    bounds: BoundsMethod = "lp"
    use_cutoff: bool = True
    split: Literal["none", "faces", "auto"] = "auto"
    workers: int = 0
    leaf_time_s: float | None = None
    reduce_binaries: bool = True
    ray_address: str | None = None
    max_split_depth: int = 10
    threads: int = 1
    strategy: Strategy = "auto"
    progress: ProgressCallback | None = None
