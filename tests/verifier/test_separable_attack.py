"""The separable attack's objective: its fast values are its gradient pass's values, bit for bit, and the
reference float64 violation (``SeparableProblem.violation``) within rounding."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from verifier.compiled.separable_problem import SeparableProblem
from verifier.model.certificate_io import load_certificate
from verifier.strategies.compositional.separable_attack import SeparableObjective

CHECKPOINTS = Path(__file__).resolve().parents[2] / "checkpoints"


@pytest.mark.parametrize("name", ["perf_n1_sep_n5.json", "platoon_n100.json"])
@pytest.mark.parametrize("condition", ["positivity", "decrease"])
def test_fast_values_are_the_gradient_pass_values_and_the_reference(name: str, condition: str) -> None:
    problem = SeparableProblem.from_certificate(load_certificate(CHECKPOINTS / name))
    X = np.random.default_rng(3).uniform(problem.lower, problem.upper, size=(257, problem.lower.shape[0]))
    X[:8] = np.where(np.random.default_rng(4).random((8, X.shape[1])) < 0.5, problem.lower, problem.upper)
    objective = SeparableObjective(problem, condition)
    fast = objective.values(X)
    assert np.array_equal(fast, objective.value_and_grad(X)[0])
    reference = objective.value(X)
    assert np.allclose(fast, reference, rtol=0.0, atol=1e-9 * float(np.abs(reference).max()))
