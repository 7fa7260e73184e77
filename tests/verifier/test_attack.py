"""The attack (sampling + projected gradient on the float64 forward pass) and its use by the verifier."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from verifier.compiled.problem import Problem
from verifier.model.certificate_io import load_certificate
from verifier.model.known_cases import platoon_case, scalar_case
from verifier.options import VerifyOptions
from verifier.results import Status
from verifier.strategies.attack import Objective, attack
from verifier.verify import verify_certificate

from .factories import LINEAR_2D, random_certificate

DATA = Path(__file__).resolve().parent / "data"
KNOWN_WORST = {"worst-mode-r17": 0.51305, "worst-mode-t05": 1.22381}  # Gurobi-proven (data/README.md)


def _certs():
    return [random_certificate(1), random_certificate(2, v_bias=True, clamp=0.1),
            random_certificate(3, system=LINEAR_2D), random_certificate(4, system={"kind": "platoon", "vehicles": 3,
                                                                                   "dt": 0.2}),
            load_certificate(DATA / "worst-mode-t05.json")]


@pytest.mark.parametrize("condition", ["positivity", "decrease"])
@pytest.mark.parametrize("cert", _certs(), ids=["platoon", "v-bias-clamped", "linear", "platoon3", "t05"])
def test_objective_matches_the_reference_pass_and_finite_differences(cert, condition, rng):
    problem = Problem.from_certificate(cert)
    obj = Objective(problem, condition)
    lo, hi = problem.lower, problem.upper
    X = rng.uniform(lo, hi, size=(300, lo.shape[0]))
    v, g = obj.value_and_grad(X)
    np.testing.assert_array_equal(v, problem.violation(condition, X))
    h = 1e-7
    E = np.eye(lo.shape[0])
    fd = np.stack([(obj.value(X + h * E[k]) - obj.value(X - h * E[k])) / (2 * h) for k in range(lo.shape[0])], 1)
    # piecewise linear: the gradient is exact away from kinks, which a few samples may straddle
    close = np.all(np.abs(fd - g) <= 1e-5 * (1 + np.abs(g)), axis=1)
    assert close.mean() > 0.9


@pytest.mark.parametrize("cert", _certs(), ids=["platoon", "v-bias-clamped", "linear", "platoon3", "t05"])
def test_attack_returns_a_point_in_the_box_with_its_float64_value(cert):
    problem = Problem.from_certificate(cert)
    lo, hi = problem.lower, problem.upper
    for condition in ("positivity", "decrease"):
        r = attack(problem, condition, lo, hi, 2.0, rounds=1)
        assert r.point is not None and np.all(r.point >= lo) and np.all(r.point <= hi)
        assert r.violation == float(problem.violation(condition, r.point)[0])
        # better than the samples it started from
        X = np.random.default_rng(0).uniform(lo, hi, size=(2000, lo.shape[0]))
        assert r.violation >= problem.violation(condition, X).max() - 1e-12


def test_attack_reaches_the_closed_form_worst_of_a_scalar_system():
    cert, worst = scalar_case(0.9, 0.2, 0.5, 2.0, eps2=0.05)
    problem = Problem.from_certificate(cert)
    r = attack(problem, "decrease", problem.lower, problem.upper, 2.0, rounds=1)
    assert r.violation == pytest.approx(worst, rel=1e-9)


@pytest.mark.slow
@pytest.mark.xdist_group("worst-mode-reference")  # one worker solves each reference case once
@pytest.mark.parametrize("name", sorted(KNOWN_WORST))
def test_reference_cases_worst_mode_within_one_percent(name, worst_mode_reference):
    """Issue 15: worst mode used to return unknown (r17, 0.0 after 120 s) or 0.104 (t05, worst 1.224); here
    16 s (``conftest.worst_mode_reference``, the report shared with ``test_independent_attack``)."""
    cert = load_certificate(DATA / f"{name}.json")
    r = worst_mode_reference(name).conditions["decrease"]
    assert r.status is Status.VIOLATED
    problem = Problem.from_certificate(cert)
    assert r.max_violation == float(problem.violation("decrease", np.asarray(r.counterexample))[0])
    assert r.max_violation <= KNOWN_WORST[name] * (1 + 1e-4)  # never above a proven optimum
    assert r.max_violation >= 0.99 * KNOWN_WORST[name]


def test_prove_mode_stops_at_the_attacks_counterexample():
    case = platoon_case(2, holds=False)
    report = verify_certificate(case.certificate, VerifyOptions.of(mode="prove", time_limit_s=60))
    for name, r in report.conditions.items():
        assert r.status is Status.VIOLATED
        assert r.subproblems == 0 and "attack" in r.message
        x = np.asarray(r.counterexample)
        assert r.max_violation == float(Problem.from_certificate(case.certificate).violation(name, x)[0]) > 0


@pytest.mark.slow
def test_attack_never_turns_a_holding_case_violated():
    for vehicles in (1, 2):
        case = platoon_case(vehicles, holds=True)
        report = verify_certificate(case.certificate, VerifyOptions.of(mode="worst", time_limit_s=60))
        assert report.verified, report
        for r in report.conditions.values():
            assert r.max_violation is None or r.max_violation <= 0.0


class _Clock:
    """A fake ``time.perf_counter``: time passes only when the objective is evaluated (``cost`` s a call)."""

    def __init__(self, cost: float):
        self.now, self.cost = 0.0, cost

    def perf_counter(self) -> float:
        return self.now

    def spend(self, method):
        def timed(obj, X):
            self.now += self.cost
            return method(obj, X)
        return timed


def test_attack_keeps_its_budget_inside_a_round(monkeypatch):
    """Issue 21 item 7: one round at N = 100 took 42 s of a 4 s budget (a gradient step cost 0.1 s);
    the deadline now holds within the round: PGD and the coordinate search stop at it."""
    import verifier.strategies.attack as attack_mod

    cert = random_certificate(4, system={"kind": "platoon", "vehicles": 3, "dt": 0.2})
    problem = Problem.from_certificate(cert)
    clock = _Clock(0.1)
    monkeypatch.setattr(attack_mod, "time", clock)
    monkeypatch.setattr(Objective, "value_and_grad", clock.spend(Objective.value_and_grad))
    monkeypatch.setattr(Objective, "values", clock.spend(Objective.values))
    r = attack(problem, "decrease", problem.lower, problem.upper, 4.0, stop_at_violation=False, rounds=1)
    assert r.point is not None and r.violation == float(problem.violation("decrease", r.point)[0])
    assert r.time_s <= 4.0 + 0.2  # at most one step past the deadline (a full round: 120 + 49 calls, 17 s)
