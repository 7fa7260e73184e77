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
