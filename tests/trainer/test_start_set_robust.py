"""trainer.start_set with the leader's bound (issue 30): the robust fit, its certificate, its counterexamples."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from trainer.learning.dataset import ViolationSet
from trainer.start_set import (
    StartSetConfig,
    certificate,
    config_error,
    contractive_forms,
    counterexamples,
    main,
    robust_sample_violation,
)
from verifier.claims.robust import ROBUST_INVARIANCE, ROBUST_LEVEL, robust_violation
from verifier.claims.sublevel import sample_sublevel
from verifier.compiled.problem import Problem
from verifier.model.certificate_io import parse_certificate
from verifier.options import VerifyOptions
from verifier.results import Status
from verifier.verify import verify_certificate

ROOT = Path(__file__).resolve().parents[2]


def test_the_certificate_declares_the_leader_bound_only_when_set():
    C = contractive_forms(StartSetConfig(vehicles=1), 0.99, directions=2000)
    robust = certificate(C, 0.9, StartSetConfig(vehicles=1, leader_accel_max=0.5))
    assert robust.system.leader_accel_max == 0.5
    assert certificate(C, 0.9, StartSetConfig(vehicles=1)).system.leader_accel_max is None


def test_the_sampled_robust_violation_agrees_with_the_construction():
    """robust_n1 (the maximal robust invariant polytope of k = (1, 2) at a_max = 1, verified) shows no sampled
    violation; at 4 m/s^2 (the issue's brake) its own S is left by a_0 = -4 (independent: f + dt a_0 by hand)."""
    doc = json.loads((ROOT / "checkpoints" / "robust_n1.json").read_text())
    problem = Problem.from_certificate(parse_certificate(doc))
    X = sample_sublevel(problem, 20000, seed=3)
    assert robust_sample_violation(problem, X) <= 0.0
    doc["system"]["leader_accel_max"] = 4.0
    strong = Problem.from_certificate(parse_certificate(doc))
    assert robust_sample_violation(strong, X) > 0.0
    F = strong.f(X)
    by_hand = np.maximum(strong.V(F + [0.0, -0.4]), strong.V(F + [0.0, 0.4])).max() - strong.level
    assert by_hand > 0.0


def test_a_robust_counterexample_round_trips_through_the_dataset():
    """The verifier's pair (x, a_0) goes into D with its a_0 and comes back out with it; the float64 violation
    at the pair, recomputed outside the solver, is > 0."""
    config = StartSetConfig(vehicles=1, leader_accel_max=2.0)
    C = contractive_forms(config, 0.99, directions=5000)
    cert = certificate(C, 0.3, config)  # a small S: a 2 m/s^2 leader pushes V over the level
    report = verify_certificate(cert, VerifyOptions.of(workers=1, time_limit_s=60))
    assert report.conditions[ROBUST_LEVEL].status is Status.VIOLATED
    found = counterexamples(report)
    robust = [(x, d) for x, d in found if d is not None]
    assert robust and all(d.shape == (2,) and abs(d[0]) <= 2.0 + 1e-9 for _, d in robust)
    problem = Problem.from_certificate(cert)
    D = ViolationSet(2, disturbance_dim=2)
    for x, d in found:
        D.add(np.vstack([x, x * 1.01]), d)
    for k, (x, d) in enumerate(found):  # two rows per pair, in order
        assert np.array_equal(D.points[2 * k], x)
        if d is None:
            assert np.isnan(D.disturbances[2 * k: 2 * k + 2]).all()
            continue
        assert np.array_equal(D.disturbances[2 * k], d) and np.array_equal(D.disturbances[2 * k + 1], d)
        worst = max(robust_violation(problem, c, x[None, :], d[None, :])[0] for c in (ROBUST_LEVEL, ROBUST_INVARIANCE))
        assert worst > 0.0
    points, dists = D.sample_pairs(np.random.default_rng(0), 50)
    assert points.shape == (50, 2) and dists.shape == (50, 2)
    again = ViolationSet(2, disturbance_dim=2)
    again.load(D.state(), D.disturbances)
    assert np.array_equal(again.points, D.points) and np.array_equal(again.disturbances, D.disturbances,
                                                                        equal_nan=True)


def test_a_plain_dataset_is_unchanged():
    D = ViolationSet(2)
    D.add(np.ones((3, 2)))
    assert D.disturbances.shape == (3, 0) and len(D) == 3
    with pytest.raises(ValueError, match="keeps no disturbances"):
        D.add(np.ones(2), np.zeros(1))


@pytest.mark.parametrize("bound", ["-1", "nan", "inf"])
def test_a_bad_bound_is_refused_in_one_line(tmp_path, monkeypatch, capsys, bound):
    import trainer.start_set as start_set

    monkeypatch.setattr(start_set, "run", lambda *a: pytest.fail("trained with a bad bound"))
    assert main(["--leader-accel-max", bound, "--out", str(tmp_path / "c.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("python -m trainer.start_set: error: --leader-accel-max") and "\n" not in err
    assert config_error(StartSetConfig(leader_accel_max=0.0)) is None


@pytest.mark.slow
def test_a_short_robust_run_writes_a_certificate_the_verifier_proves_robust(tmp_path, caplog):
    """N = 1, a_max = 0.1 m/s^2, a short fit (about 20 s of CPU): the file declares the bound, its robust
    claim is verified by a fresh verifier call, and the progress says the robust conditions."""
    out = tmp_path / "robust.json"
    caplog.set_level("INFO")
    code = main(["--vehicles", "1", "--leader-accel-max", "0.1", "--steps", "100", "--samples", "512", "--rounds", "1",
                 "--initial-target", "0.3", "--start-set-target", "0.3", "--level-tries", "2", "--out", str(out)])
    assert code == 0
    cert = parse_certificate(json.loads(out.read_text()))
    assert cert.system.leader_accel_max == 0.1 and cert.claim is not None
    report = verify_certificate(cert, VerifyOptions.of(workers=1, time_limit_s=60))
    assert report.verified
    assert {ROBUST_LEVEL, ROBUST_INVARIANCE} <= set(report.conditions)
    assert report.guarantee is not None and report.guarantee.leader_accel_max == 0.1
    assert "leader |a_0| <= 0.1 m/s^2" in caplog.text and "robust_level verified" in caplog.text
    meta = json.loads(out.read_text())["metadata"]
    assert meta["verified"] is True and meta["trainer"]["config"]["leader_accel_max"] == 0.1
