"""Audit of issue 15's attack (``verifier/strategies/attack.py``): every point it reports is what it says it is.

The evidence is the independent float64 pass of ``tests/verifier/independent.py`` on the JSON:

* every point the attack returns lies in the box and re-evaluates to the violation it reports, and a
  reported violation > 0 is a violation;
* every ``violated`` verdict of the verifier (attack on, prove and worst mode, in other units of V too)
  has a counterexample that re-evaluates as one, in the certificate's own units;
* in worst mode, the reported worst is not beaten by 100k independent samples where it is claimed
  proven (``upper_bound``), and the reference cases' reported worst is at least what our sampling finds.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from tests.verifier import independent as ind
from verifier.compiled.problem import Problem
from verifier.model.certificate import Certificate
from verifier.model.known_cases import platoon_case
from verifier.options import VerifyOptions
from verifier.verify import verify_certificate

if importlib.util.find_spec("verifier.strategies.attack") is None:
    pytest.skip("no attack on this branch (verifier/strategies/attack.py, issue 15)", allow_module_level=True)

from verifier.strategies.attack import attack  # noqa: E402  (only where the feature exists)

DATA = Path(__file__).resolve().parent / "data"


def random_document(seed: int, system: str = "platoon", bias: bool = True, clamp: float = 0.5) -> dict:
    """A random certificate (two hidden layers of 6, slope 0.1, biases, an active clamp) that fails."""
    rng = np.random.default_rng(seed)
    n = 4 if system == "platoon" else 3

    def net(sizes: list[int]) -> list[dict]:
        return [{"weight": rng.normal(0, 1 / np.sqrt(a), size=(b, a)).tolist(),
                 "bias": rng.normal(0, 0.1, size=b).tolist() if bias else None}
                for a, b in zip(sizes[:-1], sizes[1:], strict=True)]

    act = {"kind": "leaky_relu", "negative_slope": 0.1}
    sys_doc = ({"kind": "platoon", "vehicles": 2, "dt": 0.1} if system == "platoon" else
               {"kind": "linear", "A": (np.eye(3) + 0.1 * rng.normal(size=(3, 3))).tolist(),
                "B": rng.normal(size=(3, 1)).tolist()})
    return {
        "format": "lyapcert/v1", "system": sys_doc,
        "lyapunov": {"activation": act, "layers": net([n, 6, 6, 1])},
        "controller": {"activation": act, "layers": net([2 if system == "platoon" else 3, 6, 1]),
                       "output_bounds": {"lower": [-clamp], "upper": [clamp]}},
        "region": {"lower": [-1.0] * n, "upper": [1.0] * n}, "eps1": 0.05, "eps2": 0.01,
    }


def documents() -> list[tuple[str, dict]]:
    docs = [(f"random-{s}-{k}", random_document(s, k)) for s in range(3) for k in ("platoon", "linear")]
    docs.append(("platoon-N2-fails", platoon_case(2, False).certificate.model_dump(mode="json", exclude_none=True)))
    docs += [(p.stem, ind.load(p)) for p in sorted(DATA.glob("worst-mode-*.json"))]
    return docs




def check_point(doc: dict, condition: str, x: np.ndarray, reported: float) -> None:
    lo, hi = ind.region_arrays(doc)
    assert np.all(x >= lo) and np.all(x <= hi), f"point {x.tolist()} outside the region"
    v, r = ind.violation_and_roundoff(doc, condition, x[None, :])
    assert abs(v[0] - reported) <= 1e-9 * max(abs(v[0]), abs(reported)) + 10 * r[0], (
        f"{condition}: reported {reported!r}, re-evaluated {v[0]!r} at {x.tolist()}")
    if reported > 0.0:
        assert v[0] > 0.0, f"{condition}: reported violation {reported:.3g} re-evaluates to {v[0]:.3g}"


@pytest.mark.slow
@pytest.mark.parametrize("condition", ["positivity", "decrease"])
def test_attack_points_re_evaluate(condition: str) -> None:
    found = 0
    for _name, doc in documents():
        problem = Problem.from_certificate(Certificate.model_validate(doc))
        lo, hi = ind.region_arrays(doc)
        res = attack(problem, condition, lo, hi, time_s=0.3, seed=0)
        if res.point is None:
            continue
        check_point(doc, condition, np.asarray(res.point, dtype=np.float64), float(res.violation))
        found += res.violation > 0.0
    assert found > 0, "the attack found no violation on any failing certificate"


WORST_MODE = ("platoon-N2-fails", "random-0-platoon")


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["prove", "worst"])
def test_violated_verdicts_re_evaluate_in_any_units(mode: str) -> None:
    for name, doc in documents():
        if mode == "worst" and name not in WORST_MODE:
            continue
        for s in (1e-8, 1e6) if mode == "prove" else (1e-8, 1.0):
            scaled = ind.scale_v(doc, s)
            report = verify_certificate(Certificate.model_validate(scaled),
                                        VerifyOptions.of(mode=mode, time_limit_s=5))
            for cond, result in report.conditions.items():
                if str(result.status) == "violated":
                    check_point(scaled, cond, np.asarray(result.counterexample, dtype=np.float64),
                                float(result.max_violation))
                if mode == "worst" and result.upper_bound is not None and str(result.status) != "unknown":
                    best, x = ind.search_violation(scaled, cond, 100_000, seed=5)
                    assert best <= result.upper_bound + 1e-9 * abs(result.upper_bound), (
                        f"{name} s={s} {cond}: a sample beats the proven worst {result.upper_bound:.6g} at {x}")


REFS = sorted(DATA.glob("worst-mode-*.json"))


@pytest.mark.slow
@pytest.mark.xdist_group("worst-mode-reference")  # one worker solves each reference case once
@pytest.mark.parametrize("path", REFS or [None], ids=lambda p: "absent" if p is None else p.stem)
def test_reference_worst_at_least_what_sampling_finds(path: Path | None, worst_mode_reference) -> None:
    """Time-limited worst mode (16 s, attack on; ``conftest.worst_mode_reference``, the report shared with
    ``test_attack``): a float64-true counterexample at least as bad as the best of 100k independent samples
    (the attack's job)."""
    if path is None:
        pytest.skip("the reference cases (tests/verifier/data/worst-mode-*.json) are not on this branch")
    doc = ind.load(path)
    result = worst_mode_reference(path.stem).conditions["decrease"]
    assert str(result.status) == "violated", f"{path.name}: {result.status}"
    check_point(doc, "decrease", np.asarray(result.counterexample, dtype=np.float64), float(result.max_violation))
    sampled, _ = ind.search_violation(doc, "decrease", 100_000, seed=6)
    assert result.max_violation >= sampled, f"{path.name}: worst {result.max_violation} < sampled {sampled}"


def test_attack_check_can_fail() -> None:
    """The point check rejects a point whose reported violation is not its violation."""
    doc = platoon_case(2, False).certificate.model_dump(mode="json", exclude_none=True)
    with pytest.raises(AssertionError):
        check_point(doc, "decrease", np.zeros(4), 1e-3)
