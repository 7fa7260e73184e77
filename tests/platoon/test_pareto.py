"""Issue 31's fair baseline: linear:K1,K2[,UMAX], the law's form in the table, the linear front and pareto.png."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from platoon.cli import SUMMARY_HEADER, main
from platoon.controllers.registry import ControllerSpecError, build_controllers, parse_specs
from platoon.pareto import FRONT_GAINS
from verifier.cli.table import split_row

CHECKPOINTS = Path(__file__).resolve().parents[2] / "checkpoints"
SMALL = ["--vehicles", "4", "--duration", "4", "--no-progress", "--scenario", "paper-100"]


def test_the_numbers_after_linear_belong_to_it() -> None:
    assert parse_specs("linear,linear:1.2,8,5,dmpc,linear:0.6,6") == ["linear", "linear:1.2,8,5", "dmpc",
                                                                       "linear:0.6,6"]
    tuned, unbounded = build_controllers(["linear:1.2,8,5", "linear:0.6,6"])
    x = np.array([[[2.0, 2.0], [0.1, -0.05]]])  # (trials, N, 2): 18.4 -> clamped to 5; 0.06 - 0.3
    assert tuned.accel(x) == pytest.approx(np.array([[5.0, 0.12 - 0.4]]))
    assert unbounded.accel(x) == pytest.approx(np.array([[13.2, 0.06 - 0.3]]))
    assert (tuned.form, unbounded.form) == ("affine, clamped", "affine")
    assert tuned.source.spec == "linear:1.2,8,5" and "clipped to [-5, 5]" in tuned.source.description


@pytest.mark.parametrize("spec", ["linear:1", "linear:1,2,3,4", "linear:1,2,0", "linear:1,inf", "linear:a,2"])
def test_bad_linear_specs_are_one_line_errors(spec: str) -> None:
    with pytest.raises(ControllerSpecError, match="linear:K1,K2"):
        build_controllers(parse_specs(spec))


@pytest.mark.slow
def test_evaluate_labels_forms_and_draws_the_front(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # start_n1 is the certified u = clamp(1.2 e_p + 8 e_v, +-5): the tuned spec must reproduce it exactly
    start, perf = CHECKPOINTS / "start_n1.json", CHECKPOINTS / "perf_n1.json"
    out = tmp_path / "out"
    rc = main(["evaluate", "--controllers", f"linear:1.2,8,5,neural:{start},neural:{perf}", "--trials", "2",
               "--out", str(out), *SMALL])
    assert rc == 0
    data = json.loads((out / "results.json").read_text())
    res = data["controllers"]
    for key in ("rmse_spacing", "rms_jerk"):
        np.testing.assert_allclose(res["neural:start_n1"][key], res["linear:1.2,8,5"][key], rtol=1e-12)
    assert res["linear:1.2,8,5"]["form"] == "affine, clamped"
    assert res["neural:start_n1"]["affinity"]["kind"] == "affine, clamped"
    assert res["neural:start_n1"]["affinity"]["raw_deviation"] < 1e-12
    assert res["neural:perf_n1"]["affinity"]["kind"] == "nonlinear"
    assert res["neural:perf_n1"]["affinity"]["raw_deviation"] > 0.1  # two slopes: 0.80 z and 1.11 z
    front = data["linear_front"]
    assert [tuple(p["gains"]) for p in front] == list(FRONT_GAINS)
    for gains in ((0.6, 6.0), (0.9, 8.0), (1.2, 8.0), (1.6, 10.0)):
        assert gains in FRONT_GAINS
    same = next(p for p in front if tuple(p["gains"]) == (1.2, 8.0))  # the same law, the same fleet and noise
    assert same["rmse_spacing_mean"] == pytest.approx(res["linear:1.2,8,5"]["rmse_spacing_mean"], rel=1e-12)
    assert (out / "pareto.png").stat().st_size > 1000
    table = capsys.readouterr().out.splitlines()
    head = next(i for i, line in enumerate(table) if line.startswith("controller"))
    rows = {c[0]: dict(zip(SUMMARY_HEADER, c, strict=True)) for c in map(split_row, table[head + 1: head + 4])}
    assert rows["neural:start_n1"]["form"] == "affine, clamped"
    assert rows["neural:perf_n1"]["form"].startswith("nonlinear, ")


@pytest.mark.slow
def test_no_front_skips_the_family(tmp_path: Path) -> None:
    rc = main(["evaluate", "--controllers", "linear:1.2,8", "--trials", "1", "--no-front", "--out",
               str(tmp_path), *SMALL])
    assert rc == 0
    assert "linear_front" not in json.loads((tmp_path / "results.json").read_text())
    assert not (tmp_path / "pareto.png").exists()
