"""``python -m verifier`` as a user runs it: exit codes, ``--json`` shape, ``check`` tables, errors."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from verifier.model.certificate_io import certificate_to_json
from verifier.model.known_cases import platoon_case

ROOT = Path(__file__).resolve().parents[2]

def run(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "verifier", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("certs")
    out = {}
    for holds in (True, False):
        case = platoon_case(1, holds)
        p = d / f"{case.name}.json"
        p.write_text(certificate_to_json(case.certificate))
        out["ok" if holds else "bad"] = p
    return out


@pytest.mark.slow
def test_verify_json_verified(files):
    r = run("verify", str(files["ok"]), "--json")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["verified"] is True
    for name in ("positivity", "decrease"):
        res = report["conditions"][name]
        assert res["status"] == "verified"
        assert {"max_violation", "upper_bound", "counterexample", "solve_time_s", "scale", "proven"} <= set(res)
        assert res["tolerance"] == 1e-6 * res["scale"]
        assert res["proven"]["eps"] is not None and res["proven"]["statement"]
    assert report["region_of_attraction"]["rho"] > 0


@pytest.mark.slow
def test_verify_json_violated_worst(files):
    r = run("verify", str(files["bad"]), "--json", "--mode", "worst", "--condition", "decrease")
    assert r.returncode == 1
    report = json.loads(r.stdout)
    assert list(report["conditions"]) == ["decrease"]
    res = report["conditions"]["decrease"]
    assert res["status"] == "violated" and res["max_violation"] > 0 and len(res["counterexample"]) == 2


@pytest.mark.slow
def test_verify_unknown_on_time_limit():
    """A proof that cannot end in the limit is unknown (exit 3), not verified.  platoon_n3's decrease, one whole
    MILP: 2,909 nodes in 1.47 s on the 2-core machine (2026-12-25), 30x the 0.05 s limit; the generated N = 3
    case used before ended in 1 node and 0.049 s on a fast run, a verdict inside the limit."""
    p = ROOT / "checkpoints" / "platoon_n3.json"
    r = run("verify", str(p), "--json", "--condition", "decrease", "--time-limit", "0.05", "--split", "none")
    assert r.returncode == 3, r.stdout
    assert json.loads(r.stdout)["conditions"]["decrease"]["status"] == "unknown"


@pytest.mark.slow
def test_verify_human_output(files):
    r = run("verify", str(files["ok"]))
    assert r.returncode == 0 and "VERIFIED" in r.stdout and "proven: V(x) >= " in r.stdout


@pytest.mark.slow
def test_attack_time_flag(files):
    r = run("verify", str(files["bad"]), "--json", "--condition", "decrease", "--attack-time", "0")
    assert r.returncode == 1
    res = json.loads(r.stdout)["conditions"]["decrease"]
    assert res["status"] == "violated" and "attack" not in res["message"]  # found by the MILP
    r = run("verify", str(files["bad"]), "--json", "--condition", "decrease")
    assert "found by the attack" in json.loads(r.stdout)["conditions"]["decrease"]["message"]
    assert run("verify", str(files["bad"]), "--attack-time", "-1").returncode == 2


@pytest.mark.parametrize(
    ("content", "needle"),
    [("{", "not valid JSON"), ('{"format": "lyapcert/v1"}', "system"), ("[]", "JSON object")],
)
@pytest.mark.slow
def test_bad_input_exits_2_without_traceback(tmp_path, content, needle):
    p = tmp_path / "bad.json"
    p.write_text(content)
    r = run("verify", str(p))
    assert r.returncode == 2
    assert needle in r.stderr and "Traceback" not in r.stderr


@pytest.mark.slow
def test_bad_input_json_mode_prints_error_object(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text('{"format": "lyapcert/v1"}')
    r = run("verify", str(p), "--json")
    assert r.returncode == 2
    assert "system" in {f["field"] for f in json.loads(r.stdout)["fields"]}


@pytest.mark.slow
def test_usage_errors_exit_2(files):
    assert run("verify", str(files["ok"]), "--mode", "fast").returncode == 2
    assert run("verify", str(files["ok"]), "--time-limit", "-1").returncode == 2
    assert run("verify", "/nonexistent.json").returncode == 2


@pytest.mark.slow
def test_check_table_and_exit_codes(files, tmp_path):
    ok_dir = tmp_path / "ok"
    ok_dir.mkdir()
    (ok_dir / "a.json").write_text(files["ok"].read_text())
    r = run("check", str(ok_dir))
    assert r.returncode == 0 and "all verified" in r.stdout and "a.json" in r.stdout
    r = run("check", str(files["ok"]), str(files["bad"]))
    assert r.returncode == 1 and "NOT all verified" in r.stdout
    (ok_dir / "broken.json").write_text("{")
    assert run("check", str(ok_dir)).returncode == 2
    assert run("check", str(tmp_path / "empty-does-not-exist")).returncode == 2


@pytest.mark.slow
def test_schema_command():
    r = run("schema")
    assert r.returncode == 0 and json.loads(r.stdout)["title"] == "lyapcert/v1 certificate"


@pytest.fixture(scope="module")
def separable_files(tmp_path_factory) -> dict[str, Path]:
    from verifier.model.known_cases import separable_case

    d = tmp_path_factory.mktemp("separable")
    out = {}
    for kind in ("holds", "pair-fails", "decrease-fails"):
        p = d / f"{kind}.json"
        p.write_text(certificate_to_json(separable_case(3, kind).certificate))
        out[kind] = p
    return out


@pytest.mark.slow
def test_separable_is_compositional_by_default_with_parts(separable_files):
    r = run("verify", str(separable_files["holds"]), "--json")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["strategy"] == "compositional" and report["verified"] is True
    parts = report["conditions"]["decrease"]["parts"]
    assert [p["vehicles"] for p in parts if p["kind"] == "pair"] == [[1], [2, 3]]
    assert all({"status", "worst_value", "worst_y", "worst_z", "q", "upper_bound"} <= set(p) for p in parts)
    assert report["region_of_attraction"]["decay_q"] > 0
    human = run("verify", str(separable_files["holds"]))
    assert "pair vehicles 2-3" in human.stdout and "weights decay by q" in human.stdout


@pytest.mark.slow
def test_separable_strategies_and_verdicts(separable_files):
    r = run("verify", str(separable_files["pair-fails"]), "--json", "--condition", "decrease")
    assert r.returncode == 3  # unknown: a failed pair condition is no counterexample
    dec = json.loads(r.stdout)["conditions"]["decrease"]
    assert dec["status"] == "unknown" and "pair vehicle 1" in dec["message"]
    mono = run("verify", str(separable_files["pair-fails"]), "--json", "--condition", "decrease",
               "--strategy", "monolithic")
    assert mono.returncode == 0 and json.loads(mono.stdout)["strategy"] == "monolithic"
    bad = run("verify", str(separable_files["decrease-fails"]), "--json", "--condition", "decrease")
    assert bad.returncode == 1 and len(json.loads(bad.stdout)["conditions"]["decrease"]["counterexample"]) == 6


@pytest.mark.slow
def test_compositional_strategy_needs_a_separable_v(files):
    r = run("verify", str(files["ok"]), "--strategy", "compositional")
    assert r.returncode == 2 and "separable" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.slow
@pytest.mark.parametrize("command", ["verify", "check"])
def test_highs_prints_nothing(files, command):
    """HiGHS's banner and log never reach the terminal (stdout or stderr), with or without --quiet."""
    for extra in ((), ("--quiet",)):
        r = run(command, str(files["ok"]), *extra)
        assert r.returncode == 0, r.stderr
        out = r.stdout + r.stderr
        for needle in ("Running HiGHS", "Copyright", "THIRD_PARTY", "Coefficient ranges", "MIP has", "LP has"):
            assert needle not in out  # the banner and the solver log (our own messages name HiGHS's tolerances)


@pytest.mark.slow
def test_verbose_sends_the_solver_log_to_stderr(files):
    r = run("verify", str(files["ok"]), "--json", "--condition", "positivity", "--verbose")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["verified"] is True  # stdout stays one JSON object
    assert "MIP has" in r.stderr or "Solving" in r.stderr or "LP has" in r.stderr


def test_flags_are_derived_from_the_option_fields():
    """Every option field with a flag is reachable under its own name; old spellings are aliases."""
    import dataclasses

    from verifier.cli.main import build_parser
    from verifier.options import GROUPS

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command").choices["verify"]
    flags = {s for a in sub._actions for s in a.option_strings}
    for cls in GROUPS.values():
        for f in dataclasses.fields(cls):
            if f.metadata.get("flag", True):
                assert "--" + f.name.replace("_", "-") in flags
    assert {"--time-limit", "--split-after", "--no-cutoff", "--no-reductions"} <= flags


def _silent_listener() -> socket.socket:
    """A loopback TCP port that accepts connections and never answers (a wrong address, not a Ray cluster)."""
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(8)
    return s


@pytest.mark.slow
@pytest.mark.parametrize("form", ["{host}:{port}", "ray://{host}:{port}"])
def test_ray_refused_exits_4_with_one_line(files, form):
    with socket.socket() as s:  # a free port with nobody listening
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    r = run("verify", str(files["ok"]), "--ray-address", form.format(host="127.0.0.1", port=port))
    assert r.returncode == 4, r.stderr
    assert "Traceback" not in r.stderr and "cannot reach a Ray cluster" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_ray_silent_port_times_out_with_exit_4(files):
    listener = _silent_listener()
    try:
        port = listener.getsockname()[1]
        start = time.monotonic()
        r = run("verify", str(files["ok"]), "--json", "--ray-address", f"127.0.0.1:{port}",
                "--ray-connect-timeout-s", "2")
        elapsed = time.monotonic() - start
    finally:
        listener.close()
    assert r.returncode == 4, r.stderr
    expected = f"no answer from the Ray cluster at 127.0.0.1:{port} within 2 s"
    assert json.loads(r.stdout) == {"error": expected, "code": "environment"}
    assert "Traceback" not in r.stderr
    assert elapsed < 60  # the timeout, not Ray's minutes of retries (slack for interpreter start-up under load)


def test_internal_error_exits_4_with_one_line(files, monkeypatch, capsys):
    import verifier.cli.flags as cli_options
    import verifier.cli.main as cli

    def boom(*_args, **_kwargs):
        raise RuntimeError("solver state lost\nsecond line")

    monkeypatch.setattr(cli_options, "verify_certificate", boom)
    assert cli.main(["verify", str(files["ok"]), "--quiet"]) == 4
    err = capsys.readouterr().err
    assert err == "error: internal error (RuntimeError): solver state lost second line\n"


@pytest.mark.slow
def test_missing_eps_is_bad_input_naming_the_field(files, tmp_path):
    doc = json.loads(files["ok"].read_text())
    del doc["eps2"]
    p = tmp_path / "no_eps2.json"
    p.write_text(json.dumps(doc))
    r = run("verify", str(p), "--json")
    assert r.returncode == 2
    assert {"field": "eps2", "message": "Field required"} in json.loads(r.stdout)["fields"]


@pytest.mark.slow
def test_check_keeps_errors_out_of_the_table(files, tmp_path):
    (tmp_path / "broken.json").write_text("{")
    r = run("check", str(tmp_path))
    assert r.returncode == 2
    row = next(line for line in r.stdout.splitlines() if "broken.json" in line)
    assert row.split()[-1] == "-" and "JSON" not in r.stdout
    assert "not valid JSON" in r.stderr and r.stderr.count("broken.json") == 1


@pytest.mark.slow
def test_verified_report_has_no_counterexample(files):
    report = json.loads(run("verify", str(files["ok"]), "--json", "--mode", "worst").stdout)
    for res in report["conditions"].values():
        assert res["status"] == "verified" and res["counterexample"] is None
        assert res["worst_point"] is None or res["max_violation"] <= res["tolerance"]
    bad = json.loads(run("verify", str(files["bad"]), "--json", "--condition", "decrease").stdout)
    res = bad["conditions"]["decrease"]
    assert res["status"] == "violated" and res["counterexample"] and res["worst_point"] is None


@pytest.mark.slow
def test_check_jobs_keeps_the_rows_and_their_order() -> None:
    """``check --jobs 2`` (two processes) prints the same rows, in the files' order, as ``--jobs 1``; only the
    time column may differ."""
    files = [str(ROOT / "checkpoints" / n) for n in ("platoon_n1.json", "perf_n1.json", "robust_lin_hw5.json")]

    def rows(jobs: str) -> list[list[str]]:
        r = run("check", *files, "--jobs", jobs, "--quiet")
        assert r.returncode == 0, r.stdout + r.stderr
        lines = [line.split() for line in r.stdout.splitlines()[1:-1]]
        return [cells[:5] + cells[6:] for cells in lines]  # the time column ("platoon N=1" is two words) left out

    assert rows("2") == rows("1")
