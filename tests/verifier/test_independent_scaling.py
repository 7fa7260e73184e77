"""Audit of issue 15 (the scale rule): verdicts do not depend on the units of V or of the state.

The verdicts come from the verifier; the evidence does not: the claim's truth is settled by the
independent float64 forward pass of ``tests/verifier/independent.py`` (a constructed worst point for the
failing cases, sampling for the holding ones), and every counterexample the verifier reports is
re-evaluated with it.  Scaling is done on the JSON document, not with the verifier's helpers.

* closed-form N = 2 platoon cases (``verifier.model.known_cases.platoon_case``), holding and failing, with V
  and eps1 times s for s in 1e-8 .. 1e8 (powers of ten and 3e-7, 7.3e5): the same verdict as at s = 1;
* a barely-false claim (decrease violated by 1e-3 of V, positivity with eps1 1e-3 above its limit): never
  ``verified`` at any scale, and ``violated`` with a counterexample that re-evaluates as one;
* a barely-true claim (the same margins on the other side): ``verified`` or ``unknown``, never ``violated``;
* the state's units (region and clamp times c, bias-free networks): the same verdicts.
"""

from __future__ import annotations

import copy
import importlib.util

import numpy as np
import pytest

from tests.verifier import independent as ind
from verifier.model.certificate import Certificate
from verifier.model.known_cases import platoon_case
from verifier.options import VerifyOptions
from verifier.verify import verify_certificate

if importlib.util.find_spec("verifier.compiled.scaling") is None:
    pytest.skip("issue 15's scale rule (verifier/compiled/scaling.py) is not on this branch: the tolerance is "
                "absolute, so small units are known to flip verdicts", allow_module_level=True)

SCALES = [1e-8, 3e-7, 1e-4, 1.0, 1e4, 7.3e5, 1e8]
STATE_SCALES = [3e-7, 1e-3, 1e3]
BARELY = 1e-3


def _options() -> VerifyOptions:
    """The MILP path (the attack off where the option exists: it would find failing points first)."""
    try:
        return VerifyOptions.of(time_limit_s=60, attack_time_s=0.0)
    except TypeError:
        return VerifyOptions.of(time_limit_s=60)


def document(kind: str) -> dict:
    """N = 2 closed-form cases as JSON: ``holds``, ``fails`` (the known_cases margins), ``barely-true``,
    ``barely-false`` (decrease margin 1e-3 of V, eps1 a factor 1 -+ 1e-3 off its limit)."""
    if kind in ("holds", "fails"):
        case = platoon_case(2, kind == "holds")
        return case.certificate.model_dump(mode="json", exclude_none=True)
    holds = kind == "barely-true"
    case = platoon_case(2, holds, margin=BARELY)
    doc = case.certificate.model_dump(mode="json", exclude_none=True)
    doc["eps1"] = case.positivity_limit * (1.0 - BARELY if holds else 1.0 + BARELY)
    return doc




def scale_state(doc: dict, c: float) -> dict:
    """Region and clamp times c: the same claim for bias-free networks (V, pi positively homogeneous)."""
    out = copy.deepcopy(doc)
    out["region"] = {k: (np.asarray(v) * c).tolist() for k, v in doc["region"].items()}
    ob = out["controller"]["output_bounds"]
    out["controller"]["output_bounds"] = {k: (np.asarray(v) * c).tolist() for k, v in ob.items()}
    return out


def worst_points(doc: dict) -> dict[str, np.ndarray]:
    """Closed-form worst points (inside the box) of both conditions, from the document alone.

    ``V = ||T x||_1`` with T the first half of V's first layer; the closed loop ``M`` is read off the
    forward pass (clamp inactive); decrease is worst along ``T^-1 e_j`` for the largest column sum of
    ``|T M T^-1|``, positivity along ``T^-1 e_j`` for the largest column sum of ``|T^-1|``."""
    n = len(doc["region"]["lower"])
    T = np.asarray(doc["lyapunov"]["layers"][0]["weight"])[:n]
    M = ind.successor(doc, np.eye(n)).T
    Ti = np.linalg.inv(T)
    half = float(np.min(np.abs(doc["region"]["upper"])))
    out = {}
    for name, mat in (("decrease", np.abs(T @ M @ Ti)), ("positivity", np.abs(Ti))):
        d = Ti[:, int(mat.sum(axis=0).argmax())]
        out[name] = d * half / np.abs(d).max()
    return out


def verdicts(doc: dict) -> dict[str, object]:
    report = verify_certificate(Certificate.model_validate(doc), _options())
    return report.conditions


def default_verdicts(doc: dict) -> dict[str, object]:
    """The verdicts with the default options (the attack on), as ``python -m verifier verify`` gives."""
    return verify_certificate(Certificate.model_validate(doc), VerifyOptions.of(time_limit_s=60)).conditions


def check_evidence(doc: dict, conditions: dict) -> None:
    """Every counterexample re-evaluates as a violation; every verified claim survives 100k samples."""
    for name, result in conditions.items():
        if result.status == "violated":
            x = np.asarray(result.counterexample)[None, :]
            v, r = ind.violation_and_roundoff(doc, name, x)
            assert v[0] > r[0], f"{name}: reported counterexample {x[0].tolist()} re-evaluates to {v[0]:.3g}"
            lo, hi = ind.region_arrays(doc)
            assert np.all(x[0] >= lo) and np.all(x[0] <= hi), "counterexample outside the region"
        if result.status == "verified":
            excess, point = ind.search_violation(doc, name, 50_000)
            assert excess <= 0.0, f"{name} verified but fails by {excess:.3g} at {point.tolist()}"
            proven = getattr(result, "proven", None)
            if proven is not None:
                gap = ind.proven_excess(doc, name, proven, 50_000, seed=7)
                assert gap <= 0.0, f"{name}: the claim proven ({proven.statement}) fails by {gap:.3g}"


def test_constructed_points_settle_the_claims() -> None:
    """Evidence for the expected verdicts: the failing cases fail at their constructed points (by about
    1e-3 of V for the barely-false one), the holding ones hold there and at 200k samples."""
    for kind in ("fails", "barely-false"):
        doc = document(kind)
        for name, x in worst_points(doc).items():
            v, r = ind.violation_and_roundoff(doc, name, x[None, :])
            assert v[0] > r[0], (kind, name, v[0])
            if kind == "barely-false":
                V = ind.lyapunov(doc, x[None, :])[0]
                assert 0.2 * BARELY * V < v[0] < 5 * BARELY * V, (name, v[0] / V)
    for kind in ("holds", "barely-true"):
        doc = document(kind)
        for name in ("positivity", "decrease"):
            assert ind.search_violation(doc, name, 200_000)[0] <= 0.0, (kind, name)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["holds", "fails", "barely-true", "barely-false"])
def test_verdicts_invariant_to_the_units_of_v(kind: str) -> None:
    base = document(kind)
    seen = {}
    for s in SCALES:
        doc = ind.scale_v(base, s)
        conditions = verdicts(doc)
        check_evidence(doc, conditions)
        seen[s] = {name: str(r.status) for name, r in conditions.items()}
    statuses = {name: {s: seen[s][name] for s in SCALES} for name in ("positivity", "decrease")}
    for name, by_scale in statuses.items():
        if kind in ("holds", "fails"):
            want = "verified" if kind == "holds" else "violated"
            assert set(by_scale.values()) == {want}, f"{kind} {name}: {by_scale}"
        elif kind == "barely-false":
            assert "verified" not in by_scale.values(), f"barely-false {name} verified: {by_scale}"
            assert set(by_scale.values()) == {"violated"}, f"barely-false {name}: {by_scale}"
        else:
            assert "violated" not in by_scale.values(), f"barely-true {name} violated: {by_scale}"
            assert len(set(by_scale.values())) == 1, f"barely-true {name} verdict depends on units: {by_scale}"


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["holds", "barely-false"])
def test_verdicts_invariant_to_the_units_of_the_state(kind: str) -> None:
    base = document(kind)
    want = {name: str(r.status) for name, r in verdicts(base).items()}
    for c in STATE_SCALES:
        doc = scale_state(base, c)
        conditions = verdicts(doc)
        check_evidence(doc, conditions)
        got = {name: str(r.status) for name, r in conditions.items()}
        assert got == want, f"state scale {c}: {got} != {want} at scale 1"


def test_scaling_evidence_can_fail() -> None:
    """The evidence check rejects a verdict that contradicts it (a 'verified' on the failing case)."""

    class Fake:
        status = "verified"
        counterexample = None

    with pytest.raises(AssertionError):
        check_evidence(document("barely-false"), {"decrease": Fake()})


def anisotropic_document(big: float, eps1: float, a22: float = 0.5) -> dict:
    """Linear 2-D, ``A = diag(0.5, a22)``, ``B = 0``, ``V = big |x_1| + |x_2|`` on [-1, 1]^2, eps2 0.01:
    positivity holds iff ``eps1 <= 1``, decrease iff ``a22 <= 0.99`` (both worst at x = (0, 1), V = 1)."""
    T = np.diag([big, 1.0])
    act = {"kind": "leaky_relu", "negative_slope": 0.0}
    return {
        "format": "lyapcert/v1", "system": {"kind": "linear", "A": [[0.5, 0.0], [0.0, a22]], "B": [[0.0], [0.0]]},
        "lyapunov": {"activation": act, "layers": [{"weight": np.vstack([T, -T]).tolist(), "bias": None},
                                                   {"weight": [[1.0, 1.0, 1.0, 1.0]], "bias": None}]},
        "controller": {"activation": act, "layers": [{"weight": [[0.0, 0.0]], "bias": None}],
                       "output_bounds": {"lower": [-1.0], "upper": [1.0]}},
        "region": {"lower": [-1.0, -1.0], "upper": [1.0, 1.0]}, "eps1": eps1, "eps2": 0.01,
    }


@pytest.mark.parametrize("big", [1e3, 1e6])
def test_anisotropic_barely_false_is_not_verified(big: float) -> None:
    """A claim false by 1e-3 of V where V is small is not ``verified`` because V is large elsewhere."""
    doc = anisotropic_document(big, 1.0 + BARELY)
    x = np.array([[0.0, 1.0]])
    v, r = ind.violation_and_roundoff(doc, "positivity", x)
    assert v[0] > r[0] and abs(v[0] - BARELY) < 1e-9  # the evidence: fails by 1e-3 at (0, 1), V = 1 there
    result = default_verdicts(doc)["positivity"]
    if str(result.status) == "violated":
        check_evidence(doc, {"positivity": result})
    assert ind.search_violation(doc, "positivity", 10_000)[0] > 0.0  # the sampler sees it too
    assert str(result.status) != "verified", (
        f"V = {big:g}|x1| + |x2|: positivity verified for a false claim (fails by 1e-3 at (0, 1)); proven: "
        f"{getattr(getattr(result, 'proven', None), 'statement', None)}")


@pytest.mark.parametrize("big", [1e3, 1e7])
def test_anisotropic_barely_false_decrease_is_not_verified(big: float) -> None:
    """The decrease, false by 1e-3 of V at (0, 1), is not ``verified`` because V is large elsewhere."""
    doc = anisotropic_document(big, 0.5, a22=0.99 + BARELY)
    x = np.array([[0.0, 1.0]])
    v, r = ind.violation_and_roundoff(doc, "decrease", x)
    assert v[0] > r[0] and abs(v[0] - BARELY) < 1e-9  # the evidence
    assert ind.search_violation(doc, "decrease", 10_000)[0] > 0.0
    result = default_verdicts(doc)["decrease"]
    if str(result.status) == "violated":
        check_evidence(doc, {"decrease": result})
    assert str(result.status) != "verified", (
        f"V = {big:g}|x1| + |x2|: decrease verified for a false claim (fails by 1e-3 at (0, 1)); proven: "
        f"{getattr(getattr(result, 'proven', None), 'statement', None)}")
