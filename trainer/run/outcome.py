"""What one episode's check found: one ``ConditionOutcome`` per condition and the single verdict rule.

A condition's status is the verifier's ``Status`` (verified / violated / unknown) when the verifier
answered, else one of the trainer's own ``CheckStatus`` values:

* ``sampled``: the sampled float64 pre-check found a real violation, so no MILP was run;
* ``unchecked``: the other condition in that case (nothing is known about it);
* ``unavailable``: the verifier gave no answer (unreachable, crashed, rejected the request);
* ``skipped``: no verifier (``--no-verify``).

**The verdict rule** (``EpisodeCheck.verified``, the only place it is decided): an episode is verified
exactly when every condition's status is the verifier's ``Status.VERIFIED``, taken from a report whose own
``verified`` agrees.  A sampled check, an ``unknown``, a missing condition or an unavailable verifier is
never verified.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from trainer.learning.sampling import SampledCheck
from trainer.run.oracle import VerifierAnswer
from verifier.options import CONDITIONS
from verifier.results import ConditionResult, Status


class CheckStatus(StrEnum):
    """The trainer's statuses where the verifier has none (see the module doc)."""

    SAMPLED = "sampled"
    UNCHECKED = "unchecked"
    UNAVAILABLE = "unavailable"
    SKIPPED = "skipped"


OutcomeStatus = Status | CheckStatus


@dataclass(frozen=True)
class ConditionOutcome:
    """One condition of one episode.  ``violation``: the worst value found (units of V; > 0 violated),
    by the verifier or, for ``sampled``/``skipped``, by sampling; ``bound``: the verifier's proven upper
    bound; ``counterexample`` (2N,): a point with violation > 0, or None."""

    status: OutcomeStatus
    violation: float | None = None
    bound: float | None = None
    counterexample: np.ndarray | None = None

    @property
    def from_verifier(self) -> bool:
        """True when ``violation``/``bound`` are the verifier's (not sampled)."""
        return isinstance(self.status, Status)

    @classmethod
    def from_result(cls, result: ConditionResult | None) -> ConditionOutcome:
        """The verifier's answer for the condition (``unknown`` when the report lacks it)."""
        if result is None:
            return cls(Status.UNKNOWN)
        violation = result.max_violation
        point = result.counterexample
        cex = np.asarray(point, dtype=np.float64) if point is not None and (violation or 0) > 0 else None
        return cls(result.status, violation, result.upper_bound, cex)

    @classmethod
    def from_sample(cls, value: float, point: np.ndarray, found: CheckStatus) -> ConditionOutcome:
        """A sampled value: ``found`` if it violates (the point is the counterexample), else ``unchecked``."""
        if value > 0:
            return cls(found, value, None, np.asarray(point, dtype=np.float64))
        return cls(CheckStatus.UNCHECKED if found is CheckStatus.SAMPLED else found, value)


@dataclass(frozen=True)
class EpisodeCheck:
    """Both conditions of one episode, the verifier's answer if it was asked, and a note."""

    positivity: ConditionOutcome
    decrease: ConditionOutcome
    answer: VerifierAnswer | None = None
    note: str = ""

    @property
    def outcomes(self) -> tuple[ConditionOutcome, ConditionOutcome]:
        return self.positivity, self.decrease

    @property
    def verified(self) -> bool:
        """The verdict rule (module doc)."""
        return (
            self.answer is not None and self.answer.verified and all(o.status is Status.VERIFIED for o in self.outcomes)
        )

    @property
    def unavailable(self) -> bool:
        """True when the verifier was asked and gave no answer."""
        return all(o.status is CheckStatus.UNAVAILABLE for o in self.outcomes)

    @property
    def verifier_s(self) -> float:
        return 0.0 if self.answer is None else self.answer.elapsed_s

    @property
    def counterexamples(self) -> list[np.ndarray]:
        """The violating points, positivity's first."""
        return [o.counterexample for o in self.outcomes if o.counterexample is not None]

    @classmethod
    def sampled(cls, check: SampledCheck) -> EpisodeCheck:
        """The pre-check found a real violation; the verifier is not asked."""
        return cls(
            ConditionOutcome.from_sample(check.positivity, check.positivity_point, CheckStatus.SAMPLED),
            ConditionOutcome.from_sample(check.decrease, check.decrease_point, CheckStatus.SAMPLED),
        )

    @classmethod
    def skipped(cls, check: SampledCheck) -> EpisodeCheck:
        """No verifier; the sampled values are recorded, nothing is claimed."""
        return cls(
            ConditionOutcome(CheckStatus.SKIPPED, check.positivity),
            ConditionOutcome(CheckStatus.SKIPPED, check.decrease),
            note="no verifier: sampled check passed",
        )

    @classmethod
    def from_answer(cls, answer: VerifierAnswer) -> EpisodeCheck:
        """The verifier's answer (or its absence)."""
        if answer.report is None:
            none = ConditionOutcome(CheckStatus.UNAVAILABLE)
            return cls(none, none, answer, note=answer.error[:200])
        conditions = answer.report.conditions
        pos, dec = (ConditionOutcome.from_result(conditions.get(name)) for name in CONDITIONS)
        note = "time-limited answer (unknown): not verified" if Status.UNKNOWN in (pos.status, dec.status) else ""
        return cls(pos, dec, answer, note)
