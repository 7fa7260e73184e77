"""Typed outcomes of a verification (what the CLI prints with ``--json`` and the API returns)."""

from __future__ import annotations

import json
from enum import StrEnum
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from verifier.kinds import BoundsMethod, Mode
from verifier.progress import Progress as Progress  # re-exported: its home is verifier.progress

PartKind = Literal["pair", "supply", "positivity"]
PLATOON_ONLY = ("decay_q", "vehicle_levels", "q_star", "allowance_m", "allowance_mps")
"""Fields of ``RegionOfAttraction`` that only a platoon's separable proof fills (left out for a linear system)."""


class Status(StrEnum):
    """``verified``: proven max <= tolerance; ``violated``: a float64-checked point with violation > 0;
    ``unknown``: neither (time limit, or a solver point that did not survive the re-check)."""

    VERIFIED = "verified"
    VIOLATED = "violated"
    UNKNOWN = "unknown"


class PartResult(BaseModel):
    """One small MILP of a compositional proof (``verifier.strategies.compositional.milps``), in the units of W.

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
        None, description="float64 re-evaluated violation at `counterexample` or `worst_point` (> 0 means violated)"
    )
    upper_bound: float | None = Field(
        None, description="an upper bound on the maximum violation valid for the whole region (proven for verified)"
    )
    counterexample: list[float] | None = Field(
        None, description="a point that violates the condition (float64 violation > 0): the worst, or the first in "
        "prove mode; only for status violated"
    )
    worst_point: list[float] | None = Field(
        None, description="not violated: the point with the largest violation the solver found (<= 0), if any"
    )
    disturbance: list[float] | None = Field(
        None, description="robust claim (verifier.claims.robust): the disturbance d = (a_0 [m/s^2], w_1..w_N [m/s]) at "
        "`counterexample` or `worst_point`"
    )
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
    ran_out: Literal["time_limit"] | None = Field(None, description="what ran out before a verdict (unknown only)")
    message: str = ""
    parts: list[PartResult] | None = Field(
        None, description="compositional proofs: the small MILPs the condition follows from"
    )


class StartBox(BaseModel):
    """The start box ``s* * [lower, upper]`` in the certificate's units (m, m/s for a platoon)."""

    model_config = ConfigDict(extra="forbid")
    lower: list[float]
    upper: list[float]


class Convergence(BaseModel):
    """The time bound of the proven rate (``verifier.report_words``): on the certified set (forward invariant)
    ``V(x_k) <= (1 - rate)^k V(x_0)``, so V is below ``fraction`` of its start after ``steps`` steps, ``time_s``
    seconds at the model's sampling time ``dt_s`` (None for a system without one)."""

    model_config = ConfigDict(extra="forbid")
    fraction: float = Field(description="V below this fraction of its start value")
    rate: float = Field(description="the proven eps2 per step")
    steps: int = Field(description="the least k with (1 - rate)^k <= fraction")
    dt_s: float | None = Field(None, description="the model's sampling time [s] (a platoon's dt); None: none")
    time_s: float | None = Field(None, description="steps * dt_s [s]")
    statement: str


class RegionOfAttraction(BaseModel):
    """The certified set: ``{x : V(x) <= rho}`` with rho = min of V on the box boundary (a lower bound proven
    by MILP) under the box claim; ``{x in box : V(x) <= rho}`` with the certificate's rho under the sublevel
    claim (``verifier.claims.sublevel``).  ``start_scale``/``start_box``: the start set inside it
    (``verifier.claims.start_set``)."""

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
    q_star: float | None = Field(
        None, description="separable V with a controller linear on the followers' box: the string-stability "
        "ceiling 1 / (mu sum_k mu^k |K F^k B|) that no decay_q can exceed (verifier.claims.string_ceiling)"
    )
    allowance_m: list[float] | None = Field(
        None, description="separable V: per vehicle, the spacing-error half-width [m] of the largest box "
        "(a fraction of its region box) inside {c_i W(x_i) <= rho}, others at rest"
    )
    allowance_mps: list[float] | None = Field(
        None, description="separable V: per vehicle, the speed-error half-width [m/s] of that box"
    )
    start_scale: float | None = Field(
        None, description="s*: a proven lower bound on the largest s with s * box inside the certified set "
                          "(verifier.claims.start_set); every start with each error within s* of its bound converges "
                          "and stays in the box"
    )
    start_box: StartBox | None = Field(None, description="s* * box, in the certificate's units")
    start_claim: str | None = Field(None, description="the start set in the system's words, every coordinate at "
                                   "once (verifier.report_words)")
    convergence: Convergence | None = Field(None, description="how soon V falls below 5% of its start")


class LeaderCeiling(BaseModel):
    """The physics ceiling of the robust claim (``verifier.claims.disturbance_gain``): the worst-case gain from the
    leader's acceleration to each vehicle's spacing error under the controller's linearisation."""

    model_config = ConfigDict(extra="forbid")
    gain_k: list[float] = Field(description="K = (k_p [1/s^2], k_v [1/s]) of the linearisation u = K z")
    exact: bool = Field(description="true: the controller is this linear law on vehicle 1's box (clamp inactive); "
                                    "false: central differences at the origin")
    spacing_gain: list[float] = Field(description="G_i [m per m/s^2], i = 1..N: the l1 norm of the impulse response "
                                                  "from a_0 to e_p,i; max |e_p,i| from the origin is a_max G_i")
    ceiling_accel_max: float = Field(description="[m/s^2] the largest a_max for which the linearised loop started at "
                                                 "0 keeps every spacing error in the box: min_i b_i / G_i")
    statement: str


class RobustSetGuarantee(BaseModel):
    """The certificate's ``robust_set`` P in the user's units (``verifier.claims.robust_set``): where the
    robust guarantee's trajectories stay, per vehicle i = 1..N."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["vehicle_polytopes", "polytope"] = Field(
        "vehicle_polytopes", description="the robust_set's kind: one polygon per vehicle, or one joint polytope")
    facets: int = Field(description="m, the facets of every vehicle's polygon (vehicle_polytopes) or of P (polytope)")
    proven: bool = Field(description="robust_set_invariance and robust_set_in_box both verified")
    start_scale: float = Field(description="s*: the largest s with s * box inside P (every vehicle at once)")
    vehicle_start_scales: list[float] = Field(description="per vehicle the largest s with s * its box inside P_i "
                                                          "(polytope: s * its box, the other vehicles at 0, inside P)")
    spacing_min_m: list[float] = Field(description="the smallest spacing error e_p [m] on P_i")
    spacing_max_m: list[float] = Field(description="the largest spacing error e_p [m] on P_i")
    speed_error_min_mps: list[float] = Field(description="the smallest velocity error e_v [m/s] on P_i")
    speed_error_max_mps: list[float] = Field(description="the largest velocity error e_v [m/s] on P_i")
    min_gap_m: float | None = Field(None, description="headway + min_i spacing_min_m: every gap along every "
                                                      "trajectory from P (None without a headway)")


class UltimateGuarantee(BaseModel):
    """The ultimate bound in the user's units (``verifier.claims.guarantee``): every trajectory from the certified
    set enters ``U = {V <= rho_u}`` within ``time_s`` and stays in it, for every admissible disturbance."""

    model_config = ConfigDict(extra="forbid")
    level: float = Field(description="the claim's inner level (V's units)")
    rate: float = Field(description="the decrease rate proven on level <= V <= rho under every disturbance")
    rho_u: float = Field(description="U's level (V's units): the most V reaches one step after {V <= level}")
    steps: int | None = Field(description="steps after which every trajectory from S is in U (None: not proven)")
    time_s: float | None = Field(description="steps * dt [s]")
    proven: bool = Field(description="rho_u's MILP proven (else the errors below are the region's)")
    spacing_min_m: list[float] = Field(description="per vehicle, the smallest spacing error e_p [m] on U")
    spacing_max_m: list[float] = Field(description="per vehicle, the largest spacing error e_p [m] on U")
    speed_error_min_mps: list[float] = Field(description="per vehicle, the smallest velocity error [m/s] on U")
    speed_error_max_mps: list[float] = Field(description="per vehicle, the largest velocity error [m/s] on U")


class Guarantee(BaseModel):
    """What a report guarantees and what the proof assumes (issue 30; built by ``verifier.claims.guarantee``)."""

    model_config = ConfigDict(extra="forbid")
    leader_accel_max: float = Field(0.0, description="a_max [m/s^2] the proof allows the leader (0: constant speed)")
    velocity_disturbance_max: float = Field(0.0, description="w_max [m/s] per step on every speed error")
    start_scale: float | None = Field(None, description="s* of region_of_attraction (None: no start set proven)")
    start_box: StartBox | None = Field(None, description="s* * box, in the certificate's units")
    min_gap_m: float | None = Field(
        None, description="a proven lower bound [m] on every gap p_{i-1} - p_i along every trajectory from the "
                          "certified set (headway + the smallest spacing error on it); None without a headway")
    headway_m: float | None = Field(None, description="the declared headway d [m]; None where none is declared")
    required_gap_m: float | None = Field(None, description="the declared minimum gap g [m], if any")
    collision_free: bool | None = Field(None, description="min_gap_m > 0 (>= g where declared); None: not known")
    assumptions: list[str] = Field(description="what the guarantee assumes, in words")
    leader_ceiling: LeaderCeiling | None = Field(
        None, description="a platoon declaring leader_accel_max: the physics ceiling of the linearised loop beside "
                          "the certified a_max (left out of the JSON where None)")
    robust_set: RobustSetGuarantee | None = Field(
        None, description="a certificate with robust_set: the product set the robust guarantee keeps, in metres "
                          "(left out of the JSON where None); start_scale and min_gap_m above are then P's")
    ultimate: UltimateGuarantee | None = Field(
        None, description="a claim with ultimate: where every trajectory ends up, in metres, and how soon (left out "
                          "of the JSON where None)")


GUARANTEE_PLATOON_ONLY = ("leader_accel_max", "velocity_disturbance_max", "min_gap_m", "headway_m", "required_gap_m",
                          "collision_free")
"""The guarantee's fields that only a platoon has (left out of a linear system's JSON report)."""


class VerificationReport(BaseModel):
    """``verified`` is true only when every requested condition is ``verified``."""

    model_config = ConfigDict(extra="forbid")
    verified: bool
    conditions: dict[str, ConditionResult]
    region_of_attraction: RegionOfAttraction | None = None
    region_note: str | None = Field(None, description="why no region of attraction is reported, where none is")
    guarantee: Guarantee | None = Field(None, description="what is guaranteed, in metres, and the assumptions")
    solver: str = "highs"
    strategy: Literal["monolithic", "compositional"] = "monolithic"
    system: Literal["platoon", "linear"] | None = Field(
        None, description="the kind of system; a linear system's report has none of the region's platoon-only "
                          "fields (decay_q, vehicle_levels, q_star, allowance_m, allowance_mps)"
    )

    def json_data(self) -> dict[str, Any]:
        """The report as plain JSON data, what ``--json`` prints and the API answers: a float that is not
        finite (e.g. a decay ratio ``c_{i+1} / c_i`` that overflowed) becomes None (JSON ``null``), so the
        output is always valid JSON (no ``Infinity`` or ``NaN``).  A linear system's region leaves out the
        platoon-only fields (and its guarantee's)."""
        exclude: dict[str, set[str]] = {}
        if self.system == "linear" and self.region_of_attraction is not None:
            exclude["region_of_attraction"] = set(PLATOON_ONLY)
        if self.system == "linear" and self.guarantee is not None:
            exclude["guarantee"] = set(GUARANTEE_PLATOON_ONLY)
        if self.guarantee is not None and self.guarantee.leader_ceiling is None:  # today's report where none
            exclude["guarantee"] = exclude.get("guarantee", set()) | {"leader_ceiling"}
        if self.guarantee is not None and self.guarantee.robust_set is None:
            exclude["guarantee"] = exclude.get("guarantee", set()) | {"robust_set"}
        if self.guarantee is not None and self.guarantee.ultimate is None:
            exclude["guarantee"] = exclude.get("guarantee", set()) | {"ultimate"}
        return json.loads(self.model_dump_json(exclude=exclude or None))

    @property
    def exit_code(self) -> int:
        """CLI exit code: 0 verified, 1 some condition violated, 3 otherwise (unknown)."""
        if self.verified:
            return 0
        if any(r.status is Status.VIOLATED for r in self.conditions.values()):
            return 1
        return 3
