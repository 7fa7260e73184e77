"""python -m platoon: outputs, exit codes and one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from platoon.cli import SUMMARY_HEADER, main
from verifier.cli.table import split_row

SMALL = ["--vehicles", "4", "--duration", "3", "--horizon", "10", "--no-progress"]


@pytest.mark.slow
def test_evaluate_writes_results_and_figures(tmp_path: Path, linear_certificate: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    rc = main(["evaluate", "--controllers", f"linear,dmpc,neural:{linear_certificate}", "--scenario",
               "sinusoid", "--trials", "3", "--out", str(out), *SMALL])
    assert rc == 0
    data = json.loads((out / "results.json").read_text())
    assert data["trials"] == 3 and data["scenario"]["name"] == "sinusoid"
    assert set(data["controllers"]) == {"linear", "dmpc", "neural"}
    for res in data["controllers"].values():
        for key in ("rmse_spacing", "rmse_velocity", "rms_jerk"):
            for name in (key, f"{key}_ci95"):
                assert len(res[name]) == 4 and all(np.isfinite(res[name]))
            assert res[f"{key}_mean"] == pytest.approx(np.mean(res[key]))
            assert res[f"{key}_mean_ci95"] > 0.0
        assert isinstance(res["collisions"], int) and isinstance(res["min_gap"], float)
    for key in ("rmse_spacing", "rms_jerk"):
        np.testing.assert_allclose(data["controllers"]["neural"][key], data["controllers"]["linear"][key],
                                   atol=1e-9)
    assert "median_step_ms" in data["controllers"]["dmpc"]["solver"]
    for name in ("rmse.png", "trajectories_linear.png", "trajectories_dmpc.png", "trajectories_neural.png"):
        assert (out / name).stat().st_size > 1000
    table = capsys.readouterr().out.splitlines()
    head = next(i for i, line in enumerate(table) if line.startswith("controller"))
    header = split_row(table[head])
    assert header == list(SUMMARY_HEADER)
    rows = {cells[0]: dict(zip(header, cells, strict=True)) for cells in map(split_row, table[head + 1: head + 4])}
    assert set(rows) == {"linear", "dmpc", "neural"}
    for name, row in rows.items():  # every cell under its own title, as results.json has it
        res = data["controllers"][name]
        assert float(row["RMS jerk [m/s^3]"]) == pytest.approx(res["rms_jerk_mean"], rel=1e-3)
        assert float(row["last vehicle [m]"]) == pytest.approx(res["rmse_spacing"][-1], rel=1e-3)
        assert int(row["collisions"]) == res["collisions"]
    # issue 21 item 1: "11.751 (run 100)" ran the jerk into the certificate's N
    assert rows["neural"]["cert. N"] == "1 (run 4)" and rows["linear"]["cert. N"] == "-"
    ends = {len(line) for line in table[head: head + 4]}
    assert len(ends) == 1  # right-aligned columns: the rows end together


@pytest.mark.slow
def test_simulate_writes_one_trial(tmp_path: Path) -> None:
    args = ["simulate", "--controller", "linear", "--scenario", "hardware-5", "--out", str(tmp_path)]
    rc = main([*args, *SMALL])
    assert rc == 0
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["trials"] == 1 and data["controllers"]["linear"]["rmse_spacing_ci95"] == [None] * 4
    with np.load(tmp_path / "rollout.npz") as z:
        assert z["p"].shape == (31, 4) and z["u"].shape == (30, 4)
    assert (tmp_path / "trajectories_linear.png").exists()


@pytest.mark.parametrize(("args", "needle"), [
    (["evaluate", "--scenario", "nope"], "unknown scenario 'nope'"),
    (["evaluate", "--controllers", "linear,pid"], "unknown controller 'pid'"),
    (["evaluate", "--controllers", "neural"], "neural:PATH"),
    (["evaluate", "--controllers", "neural:/does/not/exist.json"], "cannot read"),
    (["evaluate", "--trials", "0"], "positive integer"),
    (["simulate", "--controller", "linear,dmpc"], "one controller"),
])
def test_bad_input_exits_2_with_one_line(args: list[str], needle: str, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(main([*args, "--out", str(tmp_path / "o")]))
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_unreadable_certificate_content(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "cert.json"
    bad.write_text(json.dumps({"format": "lyapcert/v1", "system": {"kind": "platoon", "vehicles": 0}}))
    assert main(["evaluate", "--controllers", f"neural:{bad}", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "system.vehicles" in err and err.count("\n") == 1


def test_module_entry_point_help() -> None:
    proc = subprocess.run([sys.executable, "-m", "platoon", "evaluate", "--help"], capture_output=True,
                          text=True, timeout=60, check=False)
    assert proc.returncode == 0
    assert "--controllers" in proc.stdout and "paper-100" in proc.stdout


@pytest.mark.slow
def test_import_is_light() -> None:
    """Importing the package, the simulator and the CLI pulls in neither matplotlib nor torch nor cvxpy."""
    code = ("import sys, platoon, platoon.cli, platoon.simulator, platoon.evaluate; "
            "print(sorted(m for m in ('matplotlib', 'torch', 'cvxpy') if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert proc.stdout.strip() == "[]"


def test_unwritable_out_fails_before_the_simulation(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """Issue 21 item 9: ``--out /proc/x`` failed only after the whole simulation."""
    import platoon.evaluate

    def no_simulation(*args: object, **kwargs: object) -> None:
        raise AssertionError("simulated before checking --out")

    monkeypatch.setattr(platoon.evaluate, "run_study", no_simulation)
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    for out in ("/proc/x", str(blocker / "sub")):
        assert main(["evaluate", "--controllers", "linear", "--out", out, *SMALL]) == 1
        err = capsys.readouterr().err
        assert err.startswith(f"python -m platoon: error: cannot write to {out}: ") and err.count("\n") == 1
