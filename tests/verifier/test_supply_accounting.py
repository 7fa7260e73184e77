"""Issue 29: the supply term of the last vehicle is accounted for where its pair group proves it with Q_N > 0.

Summing the pair conditions ``g_i - h(y) + Q_i h(z) <= b_i`` with weights c_i leaves ``-c_i Q_i h(x_i)`` for
every vehicle, the last included when ``Q_N > 0`` (it shares the 3..N pair group).  A supply bound
``-h <= b'`` on a box must therefore be paid ``c_i Q_i b'`` for every vehicle of that box with ``Q_i > 0``.
These tests compute both proven claims by hand from fabricated part bounds and compare.  Before the fix the
additive bound (``claim_bound``) left out ``c_N Q_N b'``; the rate (``decrease_rate``) was never overstated,
because vehicle N's term ``dz_N + Q_N ds_N`` never exceeds that of a vehicle of its group (same boxes, same
Q, so the same dz and ds, plus ``q dy >= 0``): the last test checks that too.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from verifier.compiled.separable_parts import group_decays
from verifier.compiled.separable_problem import SeparableProblem
from verifier.model.known_cases import separable_case
from verifier.results import PartResult, Status
from verifier.strategies.compositional.proof import Floors, claim_bound, decrease_rate

N = 5


def _problem() -> SeparableProblem:
    return SeparableProblem.from_certificate(separable_case(N, "holds").certificate)


def _decrease_parts(problem: SeparableProblem) -> list:
    """The parts the decrease is summed from (``verifier.strategies.compositional.strategy.WANTED``)."""
    return [p for p in problem.parts if p.kind in ("pair", "supply")]


def _results(problem: SeparableProblem, pair: float, supply: float) -> list[PartResult]:
    return [PartResult(name=p.name, kind=p.kind, vehicles=list(p.vehicles), status=Status.VERIFIED,
                       upper_bound=pair if p.kind == "pair" else supply, tolerance=1.0)
            for p in _decrease_parts(problem)]


def test_the_last_vehicle_is_in_the_supply_part_when_its_group_decays() -> None:
    problem = _problem()
    Q = group_decays(problem.parts, N)
    assert Q[-1] > 0.0  # vehicle N shares the 3..N group, proven with that group's q
    (supply,) = [p for p in problem.parts if p.kind == "supply"]
    assert supply.vehicles == tuple(range(1, N + 1))


def test_a_lone_last_vehicle_needs_no_supply() -> None:
    problem = SeparableProblem.from_certificate(separable_case(2, "holds").certificate)
    Q = group_decays(problem.parts, 2)
    assert Q[-1] == 0.0  # vehicle 2 is its own group (its predecessor is vehicle 1, the leader's follower)
    (supply,) = [p for p in problem.parts if p.kind == "supply"]
    assert supply.vehicles == (1,)


def test_claim_bound_pays_every_supply_term() -> None:
    problem = _problem()
    c, Q = problem.weights, group_decays(problem.parts, N)
    b_pair, b_sup = 1e-7, 3e-6
    by_hand = sum(b_pair * float(c[list(np.asarray(p.vehicles) - 1)].sum()) for p in problem.parts
                  if p.kind == "pair") + b_sup * float(c @ Q)
    got = claim_bound(problem, _decrease_parts(problem), _results(problem, b_pair, b_sup))
    assert got == pytest.approx(by_hand, rel=1e-12, abs=0.0)
    assert got - b_pair * float(c.sum()) >= b_sup * float(c[-1] * Q[-1]) * (1 - 1e-12)  # the last one included


def test_decrease_rate_includes_the_last_vehicles_supply_term() -> None:
    problem = _problem()
    Q, q = group_decays(problem.parts, N), problem.decay_ratios
    m, s = np.full(N, 0.2), 0.5
    b_pair, b_sup = 1e-7, 3e-6
    claim = decrease_rate(problem, _decrease_parts(problem), _results(problem, b_pair, b_sup), Floors(m, s), 0.0)
    floor = s * m
    terms = b_pair / floor + Q * b_sup / floor + q * np.append(b_pair / floor[:-1], 0.0)
    assert claim.delta is not None and claim.delta >= float(terms.max())
    assert claim.delta == pytest.approx(float(terms.max()), rel=1e-12, abs=0.0)
    assert terms[-1] <= terms[-2]  # vehicle N's term is dominated by its group mate's (module doc)
    assert claim.eps is not None and claim.eps <= problem.eps2 - float(terms.max()) and math.isfinite(claim.eps)
