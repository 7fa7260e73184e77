"""Compositional proofs of separable certificates: the format, the exact expansion, closed-form twins,
and the cross-check against the monolithic verifier (the two never contradict)."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from verifier.compiled.problem import CompiledNetwork, Problem
from verifier.compiled.separable_problem import SeparableProblem, expand
from verifier.model.certificate import Certificate, Network, SeparableLyapunov
from verifier.model.certificate_io import CertificateError, certificate_to_json, parse_certificate
from verifier.model.known_cases import induced_l1, modal_transform, separable_case, separable_document, vehicle_loop
from verifier.options import VerifyOptions
from verifier.results import Status
from verifier.strategies.compositional.milps import pair_values, part_values, solve_part
from verifier.verify import verify_certificate

from .factories import random_layers


def _sp(cert: Certificate) -> SeparableProblem:
    return SeparableProblem.from_certificate(cert)


def claim_violation(cert: Certificate, condition: str, X: np.ndarray) -> np.ndarray:
    """The claim's violation on the dense expansion (an independent evaluation of V)."""
    return Problem.from_certificate(cert).violation(condition, X)


SCHEMA = Path(__file__).resolve().parents[2] / "schema" / "lyapcert-v1.schema.json"


def _doc(vehicles: int = 3) -> dict:
    return json.loads(certificate_to_json(separable_case(vehicles).certificate))


# ---- the format ----------------------------------------------------------------------------------------

def test_separable_document_round_trips_and_network_kind_is_the_default():
    doc = _doc()
    cert = parse_certificate(doc)
    assert isinstance(cert.lyapunov, SeparableLyapunov)
    assert parse_certificate(json.loads(certificate_to_json(cert))) == cert
    net = expand(cert)
    mono = json.loads(certificate_to_json(net))
    assert "kind" not in mono["lyapunov"]
    assert isinstance(parse_certificate(mono).lyapunov, Network)
    mono["lyapunov"]["kind"] = "network"
    assert parse_certificate(mono) == parse_certificate({**mono, "lyapunov": net.lyapunov.model_dump()})


@pytest.mark.parametrize(
    ("change", "field", "words"),
    [
        (lambda d: d["lyapunov"].update(weights=[1.0, 0.5]), "lyapunov.weights", "expected 3"),
        (lambda d: d["lyapunov"].update(weights=[1.0, 0.0, 0.5]), "lyapunov.weights[1]", "> 0"),
        (lambda d: d["lyapunov"]["layers"][0].update(bias=[0.1] * 4), "lyapunov.layers", "bias-free"),
        (lambda d: d["lyapunov"]["supply"]["layers"][0].update(weight=[[1.0, 2.0, 3.0]] * 4),
         "lyapunov.supply.layers[0].weight", "2 columns"),
        (lambda d: d["lyapunov"].update(kind="cascade"), "lyapunov", "'cascade'"),
        (lambda d: d.update(system={"kind": "linear", "A": [[1.0] * 6] * 6, "B": [[1.0]] * 6}),
         "lyapunov.kind", "platoon"),
    ],
)
def test_bad_separable_documents_name_the_field(change, field, words):
    doc = _doc()
    change(doc)
    with pytest.raises(CertificateError) as err:
        parse_certificate(doc)
    assert any(loc == field and words in msg for loc, msg in err.value.errors), err.value.errors


def test_published_schema_accepts_both_kinds():
    jsonschema = pytest.importorskip("jsonschema")
    schema = json.loads(SCHEMA.read_text())
    sep = _doc()
    jsonschema.validate(sep, schema)
    jsonschema.validate(json.loads(certificate_to_json(expand(parse_certificate(sep)))), schema)
    bad = copy.deepcopy(sep)
    del bad["lyapunov"]["supply"]
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, schema)


def test_schema_accepts_what_the_parser_accepts_for_the_network_kind():
    """``"kind": "network"`` spelt out parses, so the published schema must accept it; other kinds do not."""
    jsonschema = pytest.importorskip("jsonschema")
    schema = json.loads(SCHEMA.read_text())
    net = json.loads(certificate_to_json(expand(parse_certificate(_doc()))))
    for kind in (None, "network"):
        doc = copy.deepcopy(net)
        if kind is not None:
            doc["lyapunov"]["kind"] = kind
        assert isinstance(parse_certificate(doc).lyapunov, Network)
        jsonschema.validate(doc, schema)
    for kind in ("separable", "other"):
        doc = copy.deepcopy(net)
        doc["lyapunov"]["kind"] = kind
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(doc, schema)
        with pytest.raises(ValueError):
            parse_certificate(doc)


# ---- exact evaluations ---------------------------------------------------------------------------------

def _random_separable(seed: int, vehicles: int, clamp: float = 0.5, box: float = 1.0) -> Certificate:
    rng = np.random.default_rng(seed)
    act = {"kind": "leaky_relu", "negative_slope": 0.1}
    doc = {
        "system": {"kind": "platoon", "vehicles": vehicles, "dt": 0.1},
        "lyapunov": {"kind": "separable", "activation": act, "layers": random_layers(rng, [2, 6, 1], False),
                     "weights": list(rng.uniform(0.2, 1.0, size=vehicles)),
                     "supply": {"activation": act, "layers": random_layers(rng, [2, 4, 1], False)}},
        "controller": {"activation": act, "layers": random_layers(rng, [2, 4, 1], True, scale=2.0),
                       "output_bounds": {"lower": [-clamp], "upper": [clamp]}},
        "region": {"lower": [-box] * (2 * vehicles), "upper": [box] * (2 * vehicles)},
        "eps1": 0.0, "eps2": 0.01,
    }
    return Certificate.model_validate(doc)


@pytest.mark.parametrize("vehicles", [1, 2, 5])
def test_expansion_is_exact(vehicles, rng):
    cert = _random_separable(3, vehicles)
    X = rng.uniform(-1, 1, size=(500, 2 * vehicles))
    mono = expand(cert)
    P = Problem.from_certificate(mono)
    np.testing.assert_allclose(P.V(X), _sp(cert).V(X), rtol=1e-12, atol=1e-12)
    direct = _sp(cert).V(P.f(X)) - (1 - cert.eps2) * _sp(cert).V(X)
    np.testing.assert_allclose(P.decrease_violation(X), direct, rtol=1e-10, atol=1e-12)


def test_decrease_is_the_weighted_sum_of_vehicle_terms(rng):
    """V(f(x)) - (1 - eps2) V(x) = sum_i c_i g(x_{i-1}, x_i): the identity the theorem sums."""
    cert = _random_separable(4, 4)
    c = np.asarray(cert.lyapunov.weights)
    X = rng.uniform(-1, 1, size=(300, 8))
    total = np.zeros(300)
    for i in range(4):
        Y = None if i == 0 else X[:, 2 * i - 2: 2 * i]
        h_y = 0.0 if Y is None else CompiledNetwork.from_model(cert.lyapunov.supply)(Y)[:, 0]
        total += c[i] * (pair_values(_sp(cert), Y, X[:, 2 * i: 2 * i + 2], 0.0) + h_y)
    np.testing.assert_allclose(total, claim_violation(cert, "decrease", X), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_part_maxima_bound_sampled_values(seed, rng):
    """Soundness against sampling: every part's proven bound is above its values at random points, and
    its reported worst value is the float64 value at its worst point."""
    cert = _random_separable(seed, 3)
    sp = _sp(cert)
    for part in sp.parts:
        res = solve_part(sp, part, VerifyOptions(), 1e-7, 60)
        lo, hi = part.box if part.pred is None or part.kind != "pair" else (
            np.concatenate([part.pred[0], part.box[0]]), np.concatenate([part.pred[1], part.box[1]]))
        P = rng.uniform(lo, hi, size=(4000, lo.shape[0]))
        assert part_values(sp, part, P).max() <= res.upper_bound + 1e-9, part.name
        point = np.concatenate([res.worst_y or [], res.worst_z])
        assert res.worst_value == pytest.approx(float(part_values(sp, part, point)[0]), abs=1e-12)
        assert res.worst_value <= res.upper_bound + 1e-9


def test_plan_groups_the_paper_box_into_three_pairs():
    k = (1.2, 8.0)
    T = modal_transform(0.1, k)
    box = ([-2, -5, -2, -2], [2, 5, 2, 2])
    cert = Certificate.model_validate(separable_document(100, T, T, 0.5 ** np.arange(100), k, box, 1e-3, 0.01))
    pairs = [p for p in _sp(cert).parts if p.kind == "pair"]
    assert [p.vehicles[0] for p in pairs] == [1, 2, 3] and pairs[2].vehicles == tuple(range(3, 101))
    assert [len([p for p in _sp(cert).parts if p.kind == kind]) for kind in ("supply", "positivity")] == [2, 2]


# ---- closed-form twins ---------------------------------------------------------------------------------

def test_twin_closed_form_pair_limit():
    """q_limit = (1 - eps2 - ||P M P^-1||_1) / ||P E P^-1||_1 from the induced l1 norms, and at q just
    above it the constructed point (y = 0, z along the worst column) violates the pair condition."""
    case = separable_case(3, "pair-fails")
    M, E = vehicle_loop(0.1, (1.2, 8.0))
    P = modal_transform(0.1, (1.2, 8.0))
    a, s = induced_l1(P @ M @ np.linalg.inv(P)), induced_l1(P @ E @ np.linalg.inv(P))
    assert case.q_limit == pytest.approx((1 - case.certificate.eps2 - a) / s)
    y, z = case.pair_point[None, :2], case.pair_point[None, 2:]
    expected = (a - (1 - case.certificate.eps2) + case.q * s) * np.abs(P @ z[0]).sum()
    assert pair_values(_sp(case.certificate), y, z, case.q)[0] == pytest.approx(expected, rel=1e-9)
    assert expected > 0


@pytest.mark.slow
@pytest.mark.parametrize("vehicles", [2, 3, 4])
@pytest.mark.parametrize("kind", ["holds", "pair-fails", "decrease-fails", "positivity-fails"])
def test_twins_both_strategies(vehicles, kind):
    case = separable_case(vehicles, kind)
    cert = case.certificate
    if case.point is not None:  # the constructed counterexample, in float64
        cond = "positivity" if kind == "positivity-fails" else "decrease"
        assert claim_violation(cert, cond, case.point)[0] > 0
    comp = verify_certificate(cert, VerifyOptions.of(time_limit_s=60))
    mono = verify_certificate(cert, VerifyOptions.of(strategy="monolithic", time_limit_s=120))
    assert comp.strategy == "compositional" and mono.strategy == "monolithic"
    for name in ("positivity", "decrease"):
        c, m = comp.conditions[name], mono.conditions[name]
        holds = case.expected[name]
        rate_rule = holds and m.status is Status.UNKNOWN
        if rate_rule:
            # the monolithic claim rules (verifier.strategies.monolithic): where positivity fails, a decrease bound
            # proves
            # only an additive slack.  (At N = 4 the expanded V is so small on the last vehicle's faces that
            # the face plan cannot keep eps2 within max_eps_loss: the level-set plan proves it relatively.)
            assert kind == "positivity-fails", (name, m)
            assert m.message.startswith("not proven as stated"), (name, m)
        else:
            assert m.status is (Status.VERIFIED if holds else Status.VIOLATED), (name, m)
        if rate_rule and kind != "pair-fails":
            assert c.status is Status.VERIFIED, (name, c)
        elif rate_rule:
            assert c.status is Status.UNKNOWN, (name, c)
        elif kind == "pair-fails" and name == "decrease":
            assert c.status is Status.UNKNOWN  # sufficient, not necessary
            failed = [p for p in c.parts if p.status is Status.VIOLATED]
            assert failed and all(p.kind == "pair" for p in failed)
            ref = pair_values(_sp(cert), case.pair_point[None, :2], case.pair_point[None, 2:], case.q)[0]
            assert max(p.worst_value for p in failed) >= ref - 1e-12
        else:
            assert c.status is m.status, (name, c)
        if c.status is Status.VIOLATED:
            value = claim_violation(cert, name, np.asarray(c.counterexample))[0]
            assert value == pytest.approx(c.max_violation, rel=1e-12)
            assert c.max_violation > 0
    assert comp.verified is (kind == "holds")


@pytest.mark.slow
def test_verified_twin_reports_parts_q_and_roa():
    case = separable_case(4, "holds")
    report = verify_certificate(case.certificate, VerifyOptions())
    dec = report.conditions["decrease"]
    # vehicle N shares the 2..N pair group (Q_N > 0), so its supply term is paid for too (issue 29)
    assert {p.name for p in dec.parts} == {"pair vehicle 1", "pair vehicles 2-4", "supply vehicles 1-4"}
    assert all(p.status is Status.VERIFIED and p.upper_bound <= p.tolerance for p in dec.parts)
    assert dec.upper_bound <= dec.tolerance
    roa = report.region_of_attraction
    c = np.asarray(case.certificate.lyapunov.weights)
    assert roa.decay_q == pytest.approx(case.q)
    np.testing.assert_allclose(roa.vehicle_levels, roa.rho / c)
    mono = verify_certificate(case.certificate, VerifyOptions.of(strategy="monolithic"))
    # the compositional rho is a lower bound of the true boundary minimum, which the monolithic one estimates
    if mono.region_of_attraction is not None:  # None where the monolithic rate rule leaves it unknown
        assert roa.rho <= mono.region_of_attraction.rho * (1 + 1e-6) + 1e-9


# ---- cross-check on non-closed-form certificates (clamp active) ------------------------------------------

def _perturbed(seed: int, vehicles: int) -> Certificate:
    """A twin off the closed form: random gains, W directions off the modal ones, modal h, q and eps2,
    clamp +-2 (active on the box).  About half hold (measured: 6 of 12 seeds for N = 2)."""
    rng = np.random.default_rng(seed)
    k = (float(rng.uniform(0.8, 1.6)), float(rng.uniform(4.0, 10.0)))
    T = modal_transform(0.1, k)
    Pw = np.diag([1.0, rng.uniform(0.5, 3.0)]) @ T + rng.normal(scale=0.02, size=(2, 2))
    Ph = np.diag([rng.uniform(0.0, 0.1), rng.uniform(0.5, 3.0)]) @ T
    q = float(rng.uniform(0.001, 0.3))
    eps2 = float(rng.choice([0.001, 0.005]))
    return Certificate.model_validate(separable_document(
        vehicles, Pw, Ph, q ** np.arange(vehicles), k, 0.5, 1e-4 * q ** vehicles, eps2, clamp=2.0))


# N = 2 (a first pair and a last vehicle) and 3 (a middle pair too); N = 4 (19 s) only adds a second middle pair
@pytest.mark.slow
@pytest.mark.parametrize("vehicles", [2, 3])
def test_compositional_and_monolithic_never_contradict(vehicles):
    tally = {"both verified": 0, "compositional unknown, monolithic verified": 0, "both refute": 0, "other": 0}
    for seed in range(8):
        cert = _perturbed(seed, vehicles)
        comp = verify_certificate(cert, VerifyOptions.of(conditions=("decrease",), time_limit_s=60))
        mono = verify_certificate(cert, VerifyOptions.of(conditions=("decrease",), strategy="monolithic",
                                                      time_limit_s=120))
        c, m = comp.conditions["decrease"], mono.conditions["decrease"]
        if c.status is Status.VERIFIED:
            assert m.status is Status.VERIFIED, (seed, m)
        if m.status is Status.VIOLATED:
            assert c.status is not Status.VERIFIED
            # refuted by the attack before any MILP (issue 19), or a failed pair MILP
            assert c.status is Status.VIOLATED or any(
                p.status is Status.VIOLATED for p in c.parts or [] if p.kind == "pair"), seed
        if c.status is Status.VIOLATED:
            assert m.status is not Status.VERIFIED, seed
        key = ("both verified" if c.status is m.status is Status.VERIFIED else
               "compositional unknown, monolithic verified" if m.status is Status.VERIFIED else
               "both refute" if m.status is Status.VIOLATED else "other")
        tally[key] += 1
    print(f"N={vehicles}: {tally}")
    assert tally["other"] == 0
    assert tally["both verified"] >= 1 and tally["both refute"] >= 1, tally  # not vacuous


# ---- units (issue 15's rule on every part) ---------------------------------------------------------------

SCALES = [1e-8, 1e-4, 1.0, 1e4, 1e8]


def _scaled(doc: dict, s: float, c: float = 1.0) -> dict:
    """W's and h's last layers and eps1 times s, every weight c_i (and eps1) times c: the same claim."""
    out = copy.deepcopy(doc)
    for net in (out["lyapunov"], out["lyapunov"]["supply"]):
        net["layers"][-1]["weight"] = (np.asarray(net["layers"][-1]["weight"]) * s).tolist()
    out["lyapunov"]["weights"] = (np.asarray(doc["lyapunov"]["weights"]) * c).tolist()
    out["eps1"] = doc["eps1"] * s * c
    return out


@pytest.mark.slow
@pytest.mark.parametrize("s", SCALES)
def test_separable_verdicts_and_bounds_at_every_scale(s):
    """A twin that holds stays verified at W scales 1e-8..1e8 (and c scaled alike), its proven claim is the
    certificate's eps1/eps2 or within the relative tolerance of it, and the per-part tolerances and bounds
    scale with s; the twin whose decrease fails is refuted at every scale, its counterexample float64
    re-checked in the certificate's own units."""
    base = _doc(3)
    doc = _scaled(base, s, c=s)
    report = verify_certificate(parse_certificate(doc), VerifyOptions.of(time_limit_s=60))
    assert report.verified, {k: (str(r.status), r.message) for k, r in report.conditions.items()}
    for r in report.conditions.values():
        assert r.scale > 0 and r.tolerance == pytest.approx(1e-6 * r.scale)
        assert r.proven is not None and r.upper_bound is not None and r.upper_bound <= r.tolerance
        for part in r.parts or []:
            assert part.upper_bound is not None and part.upper_bound <= part.tolerance
    ref = verify_certificate(parse_certificate(base), VerifyOptions.of(time_limit_s=60))
    for name in ("positivity", "decrease"):
        a, b = report.conditions[name], ref.conditions[name]
        assert 0.5 <= a.scale / b.scale / (s * s) <= 2.0  # powers of two nearest V's scale, times s^2
        for pa, pb in zip(a.parts or [], b.parts or [], strict=True):
            assert 0.5 <= pa.tolerance / pb.tolerance / s <= 2.0
    fails = json.loads(certificate_to_json(separable_case(3, "decrease-fails").certificate))
    bad = verify_certificate(parse_certificate(_scaled(fails, s)), VerifyOptions.of(time_limit_s=60))
    dec = bad.conditions["decrease"]
    assert str(dec.status) == "violated", dec.message
    x = np.asarray(dec.counterexample)
    assert claim_violation(parse_certificate(_scaled(fails, s)), "decrease", x[None, :])[0] > 0.0
