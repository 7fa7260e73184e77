"""What the verifier says: messages in the certificate's units and short, whatever N (issue 21 item 7)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from verifier.encoding.splitting import SplitPlan
from verifier.options import VerifyOptions
from verifier.results import Status
from verifier.strategies.monolithic import _result


def _driver(bound: float, time_limit_s: float) -> SimpleNamespace:
    """The parts of a ``verifier.strategies.driver.Driver`` that ``_result`` reads: one sub-problem that ran out of
    time."""
    return SimpleNamespace(
        options=VerifyOptions.of(time_limit_s=time_limit_s), best_point=np.zeros(2), best_violation=-0.5,
        bounds=[bound], proven=[False], binaries=201, nodes=0, solved=1, splits=0,
        notes=["time limit reached"], out_of_time=lambda: True,
    )


def test_a_time_limited_bound_is_stated_in_vs_units_as_the_summary_prints_it():
    """N = 100 monolithic: the summary said ``upper_bound 29.1`` (V's units) and the message ``best valid
    bound 7.28`` (the solver's, V / 4)."""
    plan = SplitPlan([(np.zeros(2), np.ones(2))], "whole", 0.0, "the whole box")
    r = _result(_driver(7.28, 20.0), plan, "", 20.0, v_scale=4.0)
    assert r.status is Status.UNKNOWN and r.ran_out == "time_limit"
    assert "best valid bound 29.1" in r.message and "7.28" not in r.message
    assert f"{r.upper_bound * 4.0:.3g}" == "29.1"  # what _in_units makes of it: the summary's number
