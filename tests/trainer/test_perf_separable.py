"""trainer.perf_separable: bad input gives one line; the committed files carry perf_n1's controller and the
weights their certified decays give (the proofs themselves: ``python -m verifier check``; the sampled
audit: tests/verifier/test_independent_checkpoints.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from trainer.perf_separable import controller_of, main

ROOT = Path(__file__).resolve().parents[2]


def test_a_file_without_a_controller_is_one_line(tmp_path, caplog):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "lyapcert/v1"}))
    with pytest.raises(ValueError, match="has no controller"):
        controller_of(bad)
    assert main(["--controller", str(bad), "--vehicles", "2", "--out", str(tmp_path / "o.json")]) == 2
    assert not (tmp_path / "o.json").exists()
    assert main(["--controller", str(tmp_path / "missing.json"), "--vehicles", "2",
                 "--out", str(tmp_path / "o.json")]) == 2


def test_one_vehicle_is_refused(tmp_path):
    with pytest.raises(SystemExit):
        main(["--controller", str(ROOT / "checkpoints" / "perf_n1.json"), "--vehicles", "1",
              "--out", str(tmp_path / "o.json")])


@pytest.mark.parametrize("n", [2, 3, 100])
@pytest.mark.parametrize(("stem", "source"), [("perf_n1_sep", "perf_n1.json"), ("softcore_sep", "softcore_n1.json"),
                                              ("softcore9_sep", "softcore9_n1.json")])
def test_committed_files_carry_their_controller_and_their_decays(n, stem, source):
    doc = json.loads((ROOT / "checkpoints" / f"{stem}_n{n}.json").read_text())
    perf = json.loads((ROOT / "checkpoints" / source).read_text())
    assert doc["controller"]["layers"] == perf["controller"]["layers"]
    assert doc["metadata"]["perf_separable"]["controller_from"] == f"checkpoints/{source}"
    meta = doc["metadata"]
    assert meta["verified"] is True and set(meta["verifier"].values()) == {"verified"}
    q = meta["perf_separable"]["certified_decays"]
    Q = [q[str(min(i, 3))] for i in range(1, n)]
    c = np.cumprod([1.0] + [(1 - meta["perf_separable"]["margin"]) * x for x in Q])
    assert np.allclose(doc["lyapunov"]["weights"], c, rtol=1e-12, atol=0)


def test_w_from_takes_a_bias_free_one_vehicle_v_only(tmp_path):
    from trainer.perf_separable import lyapunov_of
    assert lyapunov_of(ROOT / "checkpoints" / "ridge_n1.json")["slope"] == 0.1
    doc = json.loads((ROOT / "checkpoints" / "ridge_n1.json").read_text())
    biased = json.loads(json.dumps(doc))
    biased["lyapunov"]["layers"][0]["bias"] = [0.1] * 8
    wide = json.loads((ROOT / "checkpoints" / "perf_n2.json").read_text())
    for name, bad, match in (("biased", biased, "bias-free"), ("wide", wide, "2 inputs"),
                             ("none", {"format": "lyapcert/v1"}, "no network V")):
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps(bad))
        with pytest.raises(ValueError, match=match):
            lyapunov_of(path)
        assert main(["--controller", str(ROOT / "checkpoints" / "ridge_n1.json"), "--w-from", str(path),
                     "--vehicles", "2", "--out", str(tmp_path / "o.json")]) == 2
    assert not (tmp_path / "o.json").exists()


@pytest.mark.parametrize("decay", [0.3, 3e-4, 7e-6, 0.0])
def test_certified_decay_finds_decays_below_the_bisections_resolution(monkeypatch, decay):
    """The search of ``trainer.separable.certified_decay`` against a pair that holds exactly for q <= decay (the
    MILP replaced by that rule): the bisection's 2^-11 resolution, then halving for smaller decays."""
    import trainer.separable as sep
    from verifier.compiled.separable_parts import Part
    from verifier.results import Status

    class Answer:
        def __init__(self, ok):
            self.status = Status.VERIFIED if ok else Status.VIOLATED

    asked = []

    def fake(problem, part, options, tol, time_limit_s, cutoff=False):
        asked.append(part.q)
        return Answer(part.q <= decay)

    monkeypatch.setattr(sep, "solve_part", fake)
    part = Part("pair", (2,), None, (np.zeros(2), np.ones(2)), q=0.0)
    q = sep.certified_decay(None, part, None, tol=1e-6)
    assert q <= decay and all(a >= 0.0 for a in asked)
    if decay == 0.0:
        assert q == 0.0 and min(a for a in asked if a > 0.0) <= sep.SMALLEST_DECAY * 2
    else:
        assert q >= decay * (1.0 - 2.0 ** -10) - 2.0 ** -11 * (decay >= 2.0 ** -11)
