"""Audit of issue 13: separable certificates proved compositionally (``--strategy compositional``).

The verdicts come from the verifier; the evidence comes only from the certificate JSON and the
independent float64 pass of ``tests/verifier/independent.py``:

* for every verdict ``verified``: the claim itself (positivity and decrease of the full V, at N = 2, 3 by
  truncating the committed separable checkpoints, and at their own N, e.g. 100) at sampled states
  (corners, faces, near-boundary, uniform and sparse states), and the theorem's three conditions (pair,
  supply, per-vehicle positivity) at sampled points, within each part's stated tolerance;
* for every ``violated``: the counterexample re-evaluates as a violation;
* N = 2, 3: the monolithic verifier (``--strategy monolithic``) never contradicts the compositional one;
* the closed-form twins (``verifier.model.known_cases.separable_case``) get the verdicts they must;
* scale: W and h (and eps1) times s for s in 1e-8 .. 1e8: a barely-false claim is never ``verified``.
"""

from __future__ import annotations

import copy
import importlib.util
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from tests.verifier import independent as ind
from tests.verifier.test_independent_checkpoints import PATHS
from verifier.model.certificate import Certificate
from verifier.options import VerifyOptions
from verifier.results import VerificationReport
from verifier.verify import verify_certificate

if importlib.util.find_spec("verifier.strategies.compositional.milps") is None:
    pytest.skip("no separable kind on this branch (verifier/strategies/compositional/milps.py, issue "
        "13)", allow_module_level=True)

SEPARABLE = ind.distinct_nominal([p for p in PATHS if ind.is_separable(ind.load(p))])
"""Separable checkpoints, each nominal claim once (a robust twin's nominal part is its twin's)."""
SCALES = [1e-8, 3e-7, 1e-4, 1.0, 1e4, 1e8]
BARELY = 1e-3


def _options(**fields) -> VerifyOptions:
    return VerifyOptions.of(time_limit_s=60, **fields)


def truncate(doc: dict, N: int) -> dict:
    """The first N vehicles of a separable certificate (c_1..c_N, their boxes): the theorem's conditions
    are a subset of the original's (q_N = 0 is weaker), so a proof of the original covers it."""
    out = copy.deepcopy(doc)
    out["system"]["vehicles"] = N
    out["lyapunov"]["weights"] = doc["lyapunov"]["weights"][:N]
    out["region"] = {k: v[: 2 * N] for k, v in doc["region"].items()}
    if doc.get("robust_set") is not None:  # the product set of the first N vehicles: its conditions a subset too
        out["robust_set"]["offsets"] = doc["robust_set"]["offsets"][:N]
    return out


def nominal(doc: dict) -> dict:
    """The certificate's nominal claim alone: no leader bound, no product set.  This module audits the
    compositional proof of positivity and decrease; the product set of a robust certificate is proven by
    `check` (CI) and sampled by ``test_independent_checkpoints.test_product_set_is_invariant_at_samples``,
    and proving it again here cost about a third of the N = 100 certificate's time."""
    out = copy.deepcopy(doc)
    out.pop("robust_set", None)
    out["system"].pop("leader_accel_max", None)
    return out


def verify(doc: dict, **fields):
    return verify_certificate(Certificate.model_validate(doc), _options(**fields))


Solve = Callable[[str, dict, str], VerificationReport]


@pytest.fixture(scope="module")
def solved() -> Solve:
    """``solve(name, doc, strategy)``: ``verify(doc, strategy=strategy)``, each (name, strategy) solved once in
    the module (the N = 2, 3 truncations and the twins are checked by two tests each: their own and the
    monolithic cross-check)."""
    reports: dict[tuple[str, str], VerificationReport] = {}

    def solve(name: str, doc: dict, strategy: str) -> VerificationReport:
        if (name, strategy) not in reports:
            reports[name, strategy] = verify(doc, strategy=strategy)
        return reports[name, strategy]

    return solve


INDEPENDENT = ("positivity", "decrease", "invariance")
"""The conditions ``independent`` re-evaluates; the robust claims of a separable V (issue 30) depend on the
region's rho from the report and are checked against closed forms in test_compositional_robust.py."""


def check_counterexamples(doc: dict, report) -> None:
    for name, result in report.conditions.items():
        if str(result.status) == "violated" and name in INDEPENDENT:
            x = np.asarray(result.counterexample, dtype=np.float64)
            lo, hi = ind.region_arrays(doc)
            assert np.all(x >= lo) and np.all(x <= hi), f"{name}: counterexample outside the region"
            v, r = ind.violation_and_roundoff(doc, name, x[None, :])
            assert v[0] > r[0], f"{name}: counterexample {x.tolist()} re-evaluates to {v[0]:.3g}"


def check_claims(doc: dict, report, samples: int = 200_000) -> None:
    """Every condition the report calls verified holds at ``samples`` states (beyond float64 rounding)."""
    for name, result in report.conditions.items():
        if str(result.status) == "verified" and name in INDEPENDENT:
            excess, point = ind.search_violation(doc, name, samples, seed=2)
            assert excess <= 0.0, (f"N={ind.vehicles(doc)} {name} verified but fails by {excess:.3g} at "
                                   f"{point.tolist()}")


def check_parts(doc: dict, report, samples: int = 100_000) -> None:
    """The theorem's conditions at sampled points, for every verified part, within its tolerance."""
    rng = np.random.default_rng(4)
    boxes = ind.vehicle_boxes(doc)
    for result in report.conditions.values():
        for part in getattr(result, "parts", None) or []:
            if str(part.status) != "verified":
                continue
            for i in sorted({part.vehicles[0], part.vehicles[-1]}):
                Z = ind.box_points(*boxes[i - 1], samples, rng)
                if part.kind == "pair":
                    Y = None if i == 1 else ind.box_points(*boxes[i - 2], Z.shape[0], rng)[: Z.shape[0]]
                    value = ind.pair_condition(doc, i, Y, Z[: None if Y is None else Y.shape[0]])
                elif part.kind == "supply":
                    value = ind.supply_condition(doc, Z)
                else:
                    value = ind.positivity_condition(doc, i, Z) / float(doc["lyapunov"]["weights"][i - 1])
                assert value.max() <= part.tolerance + 1e-12, (
                    f"{part.name} verified, but at vehicle {i} its value reaches {value.max():.3g} "
                    f"> tolerance {part.tolerance:.3g}")


def boundary_points(doc: dict, count: int, rng: np.random.Generator) -> np.ndarray:
    """States on the region's boundary (batch, 2N): sampled states with one coordinate moved to a bound."""
    X = ind.platoon_points(doc, count, rng)
    lo, hi = ind.region_arrays(doc)
    j = rng.integers(0, lo.shape[0], size=X.shape[0])
    side = rng.integers(0, 2, size=X.shape[0]) == 1
    X[np.arange(X.shape[0]), j] = np.where(side, hi[j], lo[j])
    return X


def check_region_of_attraction(doc: dict, report, samples: int = 20_000) -> None:
    """``rho`` is claimed to be a lower bound of V on the region's boundary: no boundary sample is lower."""
    roa = report.region_of_attraction
    if roa is None:
        return
    X = boundary_points(doc, samples, np.random.default_rng(8))
    V = ind.lyapunov(doc, X) if ind.vehicles(doc) <= ind.FULL_STATE_LIMIT else None
    if V is None:  # large N: sparse boundary states, one vehicle on its box's boundary, exactly
        c = np.asarray(doc["lyapunov"]["weights"], dtype=np.float64)
        boxes = ind.vehicle_boxes(doc)
        V = np.concatenate([c[i] * ind.forward(doc["lyapunov"], boundary_points(
            {"region": {"lower": boxes[i][0].tolist(), "upper": boxes[i][1].tolist()}, "system": {"vehicles": 1}},
            200, np.random.default_rng(i)))[:, 0] for i in range(c.shape[0])])
    assert V.min() >= roa.rho * (1 - 1e-9), f"V = {V.min():.6g} < rho = {roa.rho:.6g} on the boundary"


TRUNCATIONS = (2, 3)  # the first pair and the last vehicle (q_N = 0) at 2; a middle pair from 3 on


@pytest.mark.slow
@pytest.mark.xdist_group("compositional-reports")  # the module's `solved` cache on one worker
@pytest.mark.parametrize("path", SEPARABLE, ids=lambda p: p.name)
def test_separable_checkpoints_and_truncations(path: Path, solved: Solve) -> None:
    doc = nominal(ind.load(path))
    for N in sorted({*TRUNCATIONS, ind.vehicles(doc)}):
        if ind.vehicles(doc) < N:
            continue
        sub = truncate(doc, N)
        report = solved(f"{path.name}[:{N}]", sub, "compositional")
        assert report.verified, f"N={N}: {[(k, str(r.status)) for k, r in report.conditions.items()]}"
        check_counterexamples(sub, report)
        check_claims(sub, report, 100_000 if ind.vehicles(doc) == N <= 10 else 30_000)  # N = 100: 30,000 of 2N = 200
        check_parts(sub, report, 30_000)
        check_region_of_attraction(sub, report)


def test_no_separable_checkpoint_is_an_unchecked_gap() -> None:
    if not SEPARABLE:
        pytest.skip("no separable checkpoint on this branch (checkpoints/platoon_n100.json comes with compose)")
    assert all(ind.at_rest_is_fixed(ind.load(p)) for p in SEPARABLE), "sparse-state sampling needs pi(0)=W(0)=0"


# ---- cross-check with the monolithic verifier --------------------------------------------------------

def twin_documents() -> list[tuple[str, dict, dict[str, bool]]]:
    """The closed-form twins as JSON with their expected verdicts (skipped if known_cases lacks them)."""
    from verifier.model import known_cases

    if not hasattr(known_cases, "separable_case"):
        pytest.skip("verifier.model.known_cases has no separable_case (issue 13's closed-form twins)")
    out = []
    for N in (2, 3, 4, 5):
        for kind in ("holds", "pair-fails", "decrease-fails", "positivity-fails"):
            case = known_cases.separable_case(N, kind)
            out.append((case.name, case.certificate.model_dump(mode="json", exclude_none=True), case.expected))
    return out


@pytest.mark.slow
@pytest.mark.xdist_group("compositional-reports")  # the module's `solved` cache on one worker
def test_twins_get_their_verdicts(solved: Solve) -> None:
    for name, doc, expected in twin_documents():
        report = solved(name, doc, "compositional")
        check_counterexamples(doc, report)
        check_claims(doc, report, 50_000)
        for cond, holds in expected.items():
            status = str(report.conditions[cond].status)
            if holds:
                assert status != "violated", f"{name} {cond}: {status}"
            else:
                assert status == "violated", f"{name} {cond}: {status} (a false claim must be refuted)"
                assert ind.search_violation(doc, cond, 50_000)[0] > 0.0, f"{name}: sampling finds no violation"


def controller_variants() -> list[tuple[str, dict]]:
    """The N = 3 holding twin with a controller bias, active clamps (symmetric and not)."""
    from verifier.model import known_cases

    if not hasattr(known_cases, "separable_case"):
        return []
    base = known_cases.separable_case(3, "holds").certificate.model_dump(mode="json", exclude_none=True)
    out = []
    doc = copy.deepcopy(base)
    doc["controller"]["layers"][-1]["bias"] = [0.01]
    out.append(("twin-N3-controller-bias", doc))
    for lo, hi in ((-0.5, 0.5), (-0.05, 0.05), (-0.3, 0.05)):
        doc = copy.deepcopy(base)
        doc["controller"]["output_bounds"] = {"lower": [lo], "upper": [hi]}
        out.append((f"twin-N3-clamp[{lo},{hi}]", doc))
    return out


def _leader_moves(path: Path) -> bool:
    """Whether the certificate declares a leader bound: the monolithic strategy refuses a separable V then
    (issue 30; ``robust_n100`` has ``platoon_n100_ceiling_k07``'s networks, left out here for the same reason)."""
    return float(ind.load(path)["system"].get("leader_accel_max") or 0.0) > 0.0


def _biased_controller(path: Path) -> bool:
    """Whether the certificate's controller has a non-zero bias (a soft core or a dead zone)."""
    return any(any(b != 0.0 for b in layer.get("bias") or []) for layer in ind.load(path)["controller"]["layers"])


def _one_per_form(paths: list[Path]) -> list[Path]:
    """The first of ``paths`` for each (controller, W's widths): the monolithic expansion of certificates that
    share the controller and V's form builds the same MILP structure (perf_n1_sep_n2/_n3/_n5 beside
    perf_n1_sep_n100, platoon_n100_q beside platoon_n100); each of them is still proven and sampled by
    test_separable_checkpoints_and_truncations."""
    out, seen = [], set()
    for p in paths:
        doc = ind.load(p)
        key = (json.dumps(doc["controller"], sort_keys=True),
               tuple(len(layer["weight"]) for layer in doc["lyapunov"]["layers"]))
        if key not in seen:
            seen.add(key)
            out.append(p)
    return out


def monolithic_cases() -> list[tuple[str, dict]]:
    """The documents of the monolithic cross-check: the truncations to N = 2, 3 (N = 2 only for the ceiling
    certificates, whose 24-unit W makes the monolithic expansion slow, and only ``platoon_n100_ceiling``:
    ``_k07`` differs only in the gains, and its monolithic N = 2 took 18 s; both ceiling files' own N = 100
    and truncations are checked by test_separable_checkpoints_and_truncations; N = 2 only too for a controller
    with biases, the soft cores of ``softcore_sep_n*``: their monolithic N = 3 ran into its 60 s limit without a
    verdict, 58 and 61 s each, while N = 2 takes 4 to 5 s), the twins up to N = 3 and the controller variants."""
    docs = [(f"{p.name}[:{N}]", truncate(ind.load(p), N)) for p in _one_per_form(SEPARABLE)
            if "ceiling_k07" not in p.name and not _leader_moves(p)
            for N in ((2,) if "ceiling" in p.name or _biased_controller(p) else TRUNCATIONS)
            if ind.vehicles(ind.load(p)) >= N]
    docs += [(n, d) for n, d, _ in twin_documents() if ind.vehicles(d) <= 3]
    return docs + controller_variants()


@pytest.mark.slow
@pytest.mark.xdist_group("compositional-reports")  # the module's `solved` cache on one worker
def test_monolithic_never_contradicts_compositional(solved: Solve) -> None:
    counts = {"same verdict": 0, "compositional unknown, monolithic verified": 0}
    for name, doc in monolithic_cases():
        comp = solved(name, doc, "compositional")
        mono = verify(doc, strategy="monolithic")
        for report in (comp, mono):
            check_counterexamples(doc, report)
            check_claims(doc, report, 50_000)
        for cond in ("positivity", "decrease"):
            a, b = str(comp.conditions[cond].status), str(mono.conditions[cond].status)
            assert not (a == "verified" and b == "violated"), f"{name} {cond}: compositional verified, " \
                                                              "monolithic violated"
            assert not (b == "verified" and a == "violated"), f"{name} {cond}: monolithic verified, " \
                                                              "compositional violated"
            if a == b:
                counts["same verdict"] += 1
            elif a == "unknown" and b == "verified":
                counts["compositional unknown, monolithic verified"] += 1
    print(counts)
    assert counts["same verdict"] > 0


# ---- the scale rule on the separable parts --------------------------------------------------------------

def _l1_matrix(net: dict) -> np.ndarray:
    """P of an l1-norm network ``||P z||_1`` (hidden ``[P; -P]``)."""
    Wm = np.asarray(net["layers"][0]["weight"], dtype=np.float64)
    return Wm[: Wm.shape[0] // 2]


def barely_false(kind: str, N: int = 3) -> tuple[dict, np.ndarray]:
    """A twin made barely false (1e-3 of V), and a state where it fails, both constructed here from the
    JSON: vehicle N alone along the worst direction of ``W = ||P z||_1``."""
    from verifier.model import known_cases

    if not hasattr(known_cases, "separable_case"):
        pytest.skip("verifier.model.known_cases has no separable_case (issue 13's closed-form twins)")
    doc = known_cases.separable_case(N, "holds").certificate.model_dump(mode="json", exclude_none=True)
    P = _l1_matrix(doc["lyapunov"])
    Pi = np.linalg.inv(P)
    c_N = float(doc["lyapunov"]["weights"][-1])
    half = float(np.min(np.abs(doc["region"]["upper"][-2:])))
    if kind == "positivity":
        doc["eps1"] = c_N / np.abs(Pi).sum(axis=0).max() * (1.0 + BARELY)
        d = Pi[:, int(np.abs(Pi).sum(axis=0).argmax())]
    else:
        e = np.zeros((2, 2 * N))
        e[0, -2], e[1, -1] = 1.0, 1.0
        M = ind.successor(doc, e)[:, -2:].T  # vehicle N alone: z' = M z
        a = np.abs(P @ M @ Pi).sum(axis=0)
        doc["eps2"] = 1.0 - a.max() + BARELY
        d = Pi[:, int(a.argmax())]
    x = np.zeros(2 * N)
    x[-2:] = d * half / np.abs(d).max()
    return doc, x


def scale_w(doc: dict, s: float) -> dict:
    """W's and h's last layers and eps1 times s: the same claim and the same proof in other units."""
    out = copy.deepcopy(doc)
    for net in (out["lyapunov"], out["lyapunov"]["supply"]):
        net["layers"][-1]["weight"] = (np.asarray(net["layers"][-1]["weight"]) * s).tolist()
    out["eps1"] = doc["eps1"] * s
    return out


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["positivity", "decrease"])
def test_separable_verdicts_invariant_to_the_units_of_w(kind: str) -> None:
    base, x = barely_false(kind)
    by_scale = {}
    for s in SCALES:
        doc = scale_w(base, s)
        v, r = ind.violation_and_roundoff(doc, kind, x[None, :])
        V = ind.lyapunov(doc, x[None, :])[0]
        assert v[0] > r[0] and 0.5 * BARELY * V < v[0] < 2 * BARELY * V, (s, v[0] / V)  # the evidence
        report = verify(doc, conditions=(kind,), strategy="compositional")
        check_counterexamples(doc, report)
        by_scale[s] = str(report.conditions[kind].status)
    assert "verified" not in by_scale.values(), f"a false {kind} claim was verified: {by_scale}"


def test_compositional_audit_can_fail() -> None:
    """A deliberately broken separable certificate: the sampler finds the violation; the verifier does
    not verify it."""
    if not SEPARABLE:
        pytest.skip("no separable checkpoint on this branch")
    doc = truncate(ind.load(SEPARABLE[0]), 3)
    doc["eps2"] = 0.5
    excess, point = ind.search_violation(doc, "decrease", 20_000)
    assert excess > 0.0 and point is not None
    report = verify(doc, conditions=("decrease",))
    assert not report.verified
    check_counterexamples(doc, report)
