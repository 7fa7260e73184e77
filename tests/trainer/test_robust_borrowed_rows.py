"""bench/robust_borrowed_rows.py (issue 30): a smaller closed design's rows placed on an N-vehicle platoon."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bench import robust_borrowed_rows as br
from trainer.forms.joint_oracle import JointLoop
from trainer.robust_product import DesignError
from verifier.compiled.problem import CompiledNetwork
from verifier.model.certificate import ControllerNetwork

ROOT = Path(__file__).resolve().parents[2]
SMALL = ROOT / "checkpoints" / "robust_closure_lin_n2.json"


def _small(facets: list[list[float]], offsets: list[float], vehicles: int = 2) -> dict:
    return {"system": {"vehicles": vehicles}, "robust_set": {"kind": "polytope", "facets": facets, "offsets": offsets}}


def test_rows_reading_vehicle_1_stay_and_the_others_shift_with_their_offsets():
    doc = _small([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 2.0, 1.0], [0.5, 0.0, -1.0, 0.0]], [1.0, 2.0, 3.0])
    R, b = br.borrowed_rows(doc, 4)
    assert R.shape == (3 + 2 * 1, 8)
    assert np.array_equal(R[:3, :4], np.asarray(doc["robust_set"]["facets"])) and not R[:3, 4:].any()
    assert np.array_equal(R[3], [0, 0, 0, 0, 2.0, 1.0, 0, 0]) and np.array_equal(R[4], [0, 0, 0, 0, 0, 0, 2.0, 1.0])
    assert b.tolist() == [1.0, 2.0, 3.0, 2.0, 2.0]


@pytest.mark.parametrize("doc", [_small([[1.0, 0, 0, 0]], [1.0], vehicles=3), {"robust_set": {"kind": "product"}},
                                 {}])
def test_anything_but_a_smaller_joint_polytope_is_refused(doc):
    with pytest.raises(DesignError, match="joint polytope"):
        br.borrowed_rows(doc, 3)


def test_design_rows_are_unit_unique_and_start_at_the_small_designs_offsets():
    small = json.loads(SMALL.read_text())
    net = CompiledNetwork.from_model(ControllerNetwork.model_validate(small["controller"]))
    hw = np.asarray(small["region"]["upper"] + small["region"]["upper"][2:4], dtype=np.float64)  # N = 3
    C, start = br.design_rows(JointLoop(net, 3, 0.1, 1.0), hw, small)
    assert np.allclose(np.linalg.norm(C, axis=1), 1.0)
    assert len(np.unique(np.round(C, 9), axis=0)) == len(C)
    F = np.asarray(small["robust_set"]["facets"], dtype=np.float64)
    b = np.asarray(small["robust_set"]["offsets"], dtype=np.float64)
    both = int(np.argmax(np.abs(F[:, 0]) * np.abs(F[:, 2])))  # a row reading vehicles 1 and 2
    follower = int(np.argmax(np.abs(F[:, 2]) - np.abs(F[:, :2]).sum(axis=1)))  # one reading vehicle 2 alone
    for j in (both, follower):
        row = np.concatenate([F[j], np.zeros(2)]) / np.linalg.norm(F[j])
        hit = np.flatnonzero(np.all(np.isclose(C, row, atol=1e-9), axis=1))
        assert len(hit) == 1 and start[hit[0]] == pytest.approx(b[j] / np.linalg.norm(F[j]), rel=1e-12)
    assert not np.any(np.abs(C[:, 3]) >= 0.999) and not np.any(np.abs(C[:, 5]) >= 0.999)  # no follower e_v axis


def test_bad_input_is_one_line_and_exit_2(tmp_path, caplog):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    out = tmp_path / "out.json"
    common = ["--start-scale", "0.1", "--out", str(out)]
    assert br.main([str(SMALL), "--rows-from", str(bad), "--a-max", "1", *common]) == 2
    assert "Expecting property name" in caplog.records[-1].getMessage()
    assert br.main([str(SMALL), "--rows-from", str(SMALL), "--a-max", "0", *common]) == 2
    assert br.main([str(SMALL), "--rows-from", str(SMALL), "--a-max", "1", "--boost", "0.5", *common]) == 2
    assert "--boost in [1, 1000]" in caplog.records[-1].getMessage()
    assert br.main([str(SMALL), "--rows-from", str(SMALL), "--a-max", "1", *common]) == 2  # N = 2 from N = 2
    assert "fewer than 2 vehicles" in caplog.records[-1].getMessage()
    assert not out.exists()
    assert all(len(r.getMessage().splitlines()) == 1 for r in caplog.records if r.levelname == "ERROR")
