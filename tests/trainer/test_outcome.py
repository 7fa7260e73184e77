"""One outcome per condition and the single verdict rule: only a consistent, complete verifier report
with every condition verified is verified."""

from __future__ import annotations

import numpy as np

from trainer.learning.sampling import SampledCheck
from trainer.run.oracle import VerifierAnswer
from trainer.run.outcome import CheckStatus, EpisodeCheck
from verifier.results import ConditionResult, Status, VerificationReport


def _res(status: Status, violation: float | None = None, point: list[float] | None = None) -> ConditionResult:
    return ConditionResult(
        status=status, solve_time_s=0.0, mode="worst", tolerance=1e-6, max_violation=violation, counterexample=point
    )


def _answer(verified: bool, **conditions: ConditionResult) -> VerifierAnswer:
    return VerifierAnswer(VerificationReport(verified=verified, conditions=conditions), 1.5)


def test_both_verified_is_verified():
    check = EpisodeCheck.from_answer(_answer(True, positivity=_res(Status.VERIFIED), decrease=_res(Status.VERIFIED)))
    assert check.verified and check.verifier_s == 1.5 and check.counterexamples == []
    assert check.positivity.status is Status.VERIFIED and check.positivity.from_verifier


def test_violated_gives_its_counterexample_and_is_not_verified():
    check = EpisodeCheck.from_answer(
        _answer(False, positivity=_res(Status.VERIFIED, -0.1, [0.0, 1.0]), decrease=_res(Status.VIOLATED, 0.2, [1, 0]))
    )
    assert not check.verified
    assert check.positivity.counterexample is None  # its worst point does not violate: no counterexample
    assert [c.tolist() for c in check.counterexamples] == [[1.0, 0.0]]


def test_unknown_missing_or_inconsistent_reports_are_not_verified():
    unknown = EpisodeCheck.from_answer(_answer(False, positivity=_res(Status.VERIFIED), decrease=_res(Status.UNKNOWN)))
    assert not unknown.verified and "unknown" in unknown.note
    missing = EpisodeCheck.from_answer(_answer(True, positivity=_res(Status.VERIFIED)))
    assert missing.decrease.status is Status.UNKNOWN and not missing.verified
    # a report that says verified while a condition is not: the conditions decide, never the flag alone
    liar = EpisodeCheck.from_answer(_answer(True, positivity=_res(Status.VERIFIED), decrease=_res(Status.VIOLATED)))
    assert not liar.verified
    # and the flag must agree too
    shy = EpisodeCheck.from_answer(_answer(False, positivity=_res(Status.VERIFIED), decrease=_res(Status.VERIFIED)))
    assert not shy.verified


def test_no_answer_is_unavailable():
    check = EpisodeCheck.from_answer(VerifierAnswer(None, 3.0, 5, "unreachable (ConnectError)"))
    assert check.unavailable and not check.verified and check.counterexamples == []
    assert check.positivity.status is CheckStatus.UNAVAILABLE and "unreachable" in check.note


def test_sampled_and_skipped_are_never_verified():
    s = SampledCheck(positivity=-0.5, decrease=0.3, positivity_point=np.zeros(2), decrease_point=np.ones(2))
    sampled = EpisodeCheck.sampled(s)
    assert (sampled.positivity.status, sampled.decrease.status) == (CheckStatus.UNCHECKED, CheckStatus.SAMPLED)
    assert not sampled.verified and [c.tolist() for c in sampled.counterexamples] == [[1.0, 1.0]]
    ok = SampledCheck(positivity=-0.5, decrease=-0.3, positivity_point=np.zeros(2), decrease_point=np.ones(2))
    skipped = EpisodeCheck.skipped(ok)
    assert not skipped.verified and skipped.decrease.status is CheckStatus.SKIPPED
    assert not skipped.decrease.from_verifier and skipped.decrease.violation == -0.3
