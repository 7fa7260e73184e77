"""How to verify: typed options in four groups, each a frozen dataclass with its defaults written once.

* ``ClaimOptions``: what is claimed and what counts as proven (conditions, mode, tolerance);
* ``EncodingOptions``: how the MILPs are built (bounds, binary reductions);
* ``SearchOptions``: how the search runs (cutoff, splitting, time limit);
* ``ExecutionOptions``: where it runs (threads, workers, Ray) and who hears progress.

``VerifyOptions`` holds one of each; ``VerifyOptions.of(mode="worst", workers=1)`` routes field names to
their group, ``dataclasses.replace`` (or ``VerifyOptions.replace``) changes some.  The CLI derives its
flags from these fields (``verifier.cli.flags``): a field ``time_limit_s`` is the flag ``--time-limit-s``, a
boolean ``cutoff`` the pair ``--cutoff/--no-cutoff``; each field's ``metadata["help"]`` is its help.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from typing import Any

# re-exported for the callers that import the vocabulary with the options
from verifier.kinds import CONDITIONS as CONDITIONS
from verifier.kinds import BoundsMethod as BoundsMethod
from verifier.kinds import Condition as Condition
from verifier.kinds import Mode as Mode
from verifier.kinds import SplitKind as SplitKind
from verifier.kinds import Strategy as Strategy
from verifier.progress import ProgressCallback as ProgressCallback


def _opt(default: Any, help: str, flag: bool = True, aliases: tuple[str, ...] = (), zero_ok: bool = False) -> Any:
    return field(default=default, metadata={"help": help, "flag": flag, "aliases": aliases, "zero_ok": zero_ok})


@dataclass(frozen=True)
class ClaimOptions:
    """What is claimed: ``conditions``; ``mode`` ``prove`` stops at a proof or at the first counterexample
    (cutoff + target), ``worst`` returns the exact worst-case counterexample; ``tolerance``: verified
    means the proven max violation is <= this, relative to V's scale on the region (``verifier.compiled.scaling``:
    the MILPs are solved in exactly equivalent units where the box and V are about 1); ``max_eps_loss``:
    where that slack becomes a lowered rate (``verifier.claims.proven``), verified also needs the proven eps to be
    positive and at least ``(1 - max_eps_loss)`` times the stated one, so a slack that is small against V's
    largest values but large against the claim's own margin (an anisotropic box) never reads as verified."""

    conditions: tuple[Condition, ...] = _opt(CONDITIONS, "conditions to verify", flag=False)
    mode: Mode = _opt("prove", "prove: stop at a proof or the first counterexample; worst: the worst-case point")
    tolerance: float = _opt(1e-6, "verified means proven max violation <= this times V's scale on the box")
    max_eps_loss: float = _opt(0.1, "verified also needs the proven eps1/eps2 (the stated one lowered by the "
                                     "solver's slack) within this fraction of the stated one, else unknown")


@dataclass(frozen=True)
class EncodingOptions:
    """``bounds``: pre-activation bounds, ``ibp`` (interval), ``symbolic`` (intervals on the MILP's affine
    expressions, successor state through A x + B u) or ``lp`` (symbolic, then LP tightening of the
    neurons still unstable).  ``reductions``: exact reductions of the binaries (a binary-free convex last
    layer of V where the objective's sign allows it, shared phase binaries between parallel or mirrored
    neurons); False gives one binary per unstable neuron, the paper's encoding."""

    bounds: BoundsMethod = _opt("lp", "pre-activation bounds: lp = symbolic intervals + LP tightening")
    reductions: bool = _opt(True, "exact binary reductions (--no-reductions: one binary per unstable neuron, "
                                  "as in the paper)")


@dataclass(frozen=True)
class SearchOptions:
    """``time_limit_s``: seconds per condition (None: no limit).  ``cutoff``: False gives the plain
    maximisation (the benchmarks' naive baseline).  ``split``: ``none`` solves the whole box; ``faces``
    the box faces / slabs around a homogeneous hole when the premises hold (else the whole box); ``auto``
    races both, whole box in one thread and faces in the others, and takes the first conclusive answer
    (faces only when ``workers`` is 1).  ``split_after_s`` (None: off; measured on the N=3 closed-form
    case: 1 s leaves took 470 s against 32 s unsplit): a sub-box whose MILP is not done after this many
    seconds is halved along its most influential coordinate (input-space branch and bound) and its
    halves solved instead, up to ``max_split_depth`` halvings.  ``strategy``: ``compositional`` proves a
    separable V by its pair MILPs (``verifier.strategies.compositional.milps``), ``monolithic`` expands it into one
    network
    and solves the MILPs above; ``auto`` picks compositional for a separable V, monolithic for a network.
    ``attack_time_s``: seconds of attack before the MILPs (``verifier.strategies.attack``: sampling and projected
    gradient on the float64 forward pass, then in worst mode exact MILPs on neighbourhoods of the best
    point; prove mode runs one round of sampling only), at most a quarter of ``time_limit_s``; 0: off."""

    time_limit_s: float | None = _opt(None, "seconds per condition", aliases=("--time-limit",))
    cutoff: bool = _opt(True, "prune with the cutoff (--no-cutoff: plain maximisation, the naive baseline)")
    split: SplitKind = _opt("auto", "faces: reduce to box faces/slabs where positive homogeneity allows; "
                                    "none: whole box; auto: race both and take the first conclusive answer")
    split_after_s: float | None = _opt(None, "input-space branch and bound: halve a sub-box whose MILP is not "
                                             "done after S seconds", aliases=("--split-after",))
    max_split_depth: int = _opt(10, "at most this many halvings of a sub-box")
    strategy: Strategy = _opt("auto", "separable V: compositional proves the pair MILPs (the default under auto); "
                                      "monolithic expands V into one network and solves the whole-platoon "
                                      "MILPs (the cross-check); auto: compositional for a separable V")
    attack_time_s: float = _opt(4.0, "seconds of sampling + projected gradient (worst mode: + neighbourhood MILPs) "
                                     "before the MILPs; 0: off", aliases=("--attack-time",), zero_ok=True)


@dataclass(frozen=True)
class ExecutionOptions:
    """``workers``: sub-problems solved in parallel threads (HiGHS releases the GIL); 0 means one per CPU
    core, 1 sequential.  ``threads``: HiGHS threads per MILP.  ``ray_address``: solve the sub-problems as
    tasks on this Ray cluster ("local" starts one in-process) instead of in local threads, reached within
    ``ray_connect_timeout_s`` seconds or not at all (``verifier.solvers.ray_executor.ExecutionError``).
    ``verbose``: HiGHS's log of every MILP on stderr.  ``progress``: called with a
    ``verifier.progress.Progress`` during long solves."""

    workers: int = _opt(0, "sub-problems solved in parallel (threads); 0 = one per CPU core")
    threads: int = _opt(1, "HiGHS threads per MILP")
    ray_address: str | None = _opt(None, "solve sub-problems on a Ray cluster: 'local', 'auto' or ray://host:port")
    ray_connect_timeout_s: float = _opt(10.0, "seconds to reach the Ray cluster before giving up (exit 4)")
    verbose: bool = _opt(False, "print HiGHS's solver log on stderr (default: HiGHS prints nothing)")
    progress: ProgressCallback | None = _opt(None, "progress callback", flag=False)

    @property
    def worker_count(self) -> int:
        """``workers`` resolved: 0 is one per CPU core (at least 1)."""
        return self.workers or (os.cpu_count() or 1)


GROUPS = {"claim": ClaimOptions, "encoding": EncodingOptions, "search": SearchOptions, "execution": ExecutionOptions}


@dataclass(frozen=True)
class VerifyOptions:
    """All options of a verification, by group (see the module doc)."""

    claim: ClaimOptions = ClaimOptions()
    encoding: EncodingOptions = EncodingOptions()
    search: SearchOptions = SearchOptions()
    execution: ExecutionOptions = ExecutionOptions()

    @classmethod
    def of(cls, **fields: Any) -> VerifyOptions:
        """``VerifyOptions`` from field names of any group (unknown names raise ``TypeError``)."""
        return cls().replace(**fields)

    def replace(self, **fields: Any) -> VerifyOptions:
        """A copy with the named fields (of any group) changed, by ``dataclasses.replace``."""
        changes: dict[str, dict[str, Any]] = {}
        for name, value in fields.items():
            group = field_group(name)
            changes.setdefault(group, {})[name] = value
        return dataclasses.replace(
            self, **{g: dataclasses.replace(getattr(self, g), **kw) for g, kw in changes.items()}
        )


def field_group(name: str) -> str:
    """The group (``claim``, ``encoding``, ``search`` or ``execution``) that holds field ``name``."""
    for group, cls in GROUPS.items():
        if name in {f.name for f in dataclasses.fields(cls)}:
            return group
    raise TypeError(f"VerifyOptions has no field {name!r}")
