"""The report in the system's own words (issue 32 item 1, issue 33 item 5): the labelled start set, the time
bound of the proven rate, the one-vehicle-at-a-time allowance, and no platoon words for a linear system."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from verifier.cli.main import _summary
from verifier.model.certificate import Certificate
from verifier.model.certificate_io import load_certificate
from verifier.model.known_cases import l1_lyapunov_layers, linear_controller_layers, separable_case
from verifier.report_words import StateWords, box_words, convergence, steps_below, within
from verifier.results import PLATOON_ONLY
from verifier.verify import verify_certificate

ROOT = Path(__file__).resolve().parents[2]
NUMBER = r"[-+]?\d[\d.]*(?:e[-+]?\d+)?"
VEHICLE = re.compile(rf"vehicles? (\d+)(?:-(\d+))? spacing error within \+-({NUMBER}) m, "
                     rf"velocity error within \+-({NUMBER}) m/s")
PLATOON_WORDS = re.compile(r"vehicle|spacing|allowance|velocity|m/s|leader|platoon", re.IGNORECASE)


def pendulum() -> Certificate:
    """The linearised inverted pendulum of issue 33 (eigenvalues 1.31, 0.69) with ``u = K x`` placing the
    closed loop's eigenvalues at 0.9 and 0.8 and ``V = ||P^-1 x||_1`` in its eigenbasis: exact, so it holds
    with eps2 up to 0.1."""
    A = np.array([[1.0, 0.1], [0.981, 1.0]])
    B = np.array([[0.0], [0.1]])
    K = np.array([[-11.81, -3.0]])
    _, P = np.linalg.eig(A + B @ K)
    T = np.linalg.inv(P).real
    return Certificate.model_validate({
        "system": {"kind": "linear", "A": A.tolist(), "B": B.tolist()},
        "lyapunov": {"activation": {"negative_slope": 0.1}, "layers": l1_lyapunov_layers(T, 0.1)},
        "controller": {"activation": {"negative_slope": 0.1}, "layers": linear_controller_layers(K, 0.1)},
        "region": {"lower": [-0.5, -0.4], "upper": [0.5, 0.4]}, "eps1": 0.01, "eps2": 0.05,
    })


def line(text: str, prefix: str) -> str:
    found = [ln for ln in text.splitlines() if ln.startswith(prefix)]
    assert len(found) == 1, text
    return found[0]


def test_within_and_grouping():
    assert within(-0.16, 0.16, "m") == "within +-0.16 m"
    assert within(-0.1, 0.3) == "within [-0.1, 0.3]"
    platoon = StateWords(6, 3, 0.1, "x(k+1) = f(x(k))")
    lower, upper = np.array([-1, -2, -1, -1, -1, -1.0]), np.array([1, 2, 1, 1, 1, 1.0])
    assert box_words(lower, upper, platoon) == (
        "vehicle 1 spacing error within +-1 m, velocity error within +-2 m/s; "
        "vehicles 2-3 spacing error within +-1 m, velocity error within +-1 m/s")
    linear = StateWords(2, None, None, "x(k+1) = A x(k) + B pi(x(k))")
    assert box_words(np.array([-1.0, 0.0]), np.array([1.0, 2.0]), linear) == "x_1 within +-1, x_2 within [0, 2]"


@pytest.mark.parametrize("eps", [1e-4, 0.004788, 0.05, 0.5, 0.95])
def test_steps_below_is_the_least_k(eps):
    k = steps_below(0.05, eps)
    assert (1 - eps) ** k <= 0.05 < (1 - eps) ** (k - 1) or k == 1
    assert k == next(j for j in range(1, 10**6) if (1 - eps) ** j <= 0.05)  # brute force


def test_convergence_in_seconds_and_in_steps():
    c = convergence(0.004788, StateWords(2, 1, 0.1, "m"))
    assert c is not None and c.steps == 625 and c.time_s == pytest.approx(62.5)
    assert "62.5 s" in c.statement and "assumes" in c.statement
    c = convergence(0.05, StateWords(2, None, None, "m"))
    assert c is not None and c.time_s is None and "59 steps" in c.statement and "no sampling time" in c.statement
    assert convergence(None, StateWords(2, None, None, "m")) is None


@pytest.mark.slow
def test_start_set_line_parses_into_the_start_box():
    """start_n2: the labelled line, parsed, gives back the JSON start box per vehicle; the time bound follows
    from the proven rate and dt = 0.1 s."""
    cert = load_certificate(ROOT / "checkpoints" / "start_n2.json")
    report = verify_certificate(cert)
    assert report.verified and report.system == "platoon"
    text = _summary(report)
    start = line(text, "start set: ")
    roa = report.region_of_attraction
    assert roa is not None and roa.start_box is not None
    lower, upper = np.array(roa.start_box.lower), np.array(roa.start_box.upper)
    covered = []
    for m in VEHICLE.finditer(start):
        first, last = int(m[1]), int(m[2] or m[1])
        for i in range(first, last + 1):
            covered.append(i)
            assert float(m[3]) == pytest.approx(upper[2 * i - 2], rel=1e-3)
            assert float(m[4]) == pytest.approx(upper[2 * i - 1], rel=1e-3)
    assert covered == [1, 2], start
    np.testing.assert_allclose(lower, -upper)
    assert "all at once" in start and "converges to 0 and stays in the box" in start
    conv = line(text, "convergence: ")
    m = re.search(rf"within ({NUMBER}) s \((\d+) steps of dt = 0.1 s\)", conv)
    assert m is not None, conv
    rate = report.conditions["decrease"].proven.eps
    steps = int(m[2])
    assert (1 - rate) ** steps <= 0.05 < (1 - rate) ** (steps - 1)
    assert float(m[1]) == pytest.approx(0.1 * steps)
    assert roa.convergence is not None and roa.convergence.steps == steps


def test_linear_report_has_no_platoon_words_or_fields():
    cert = pendulum()
    report = verify_certificate(cert)
    assert report.verified and report.system == "linear"
    text = _summary(report)
    assert PLATOON_WORDS.search(text) is None, text
    start = line(text, "start set: ")
    roa = report.region_of_attraction
    assert roa is not None and roa.start_box is not None
    m = re.search(rf"x_1 within \+-({NUMBER}), x_2 within \+-({NUMBER});", start)
    assert m is not None, start
    np.testing.assert_allclose([float(m[1]), float(m[2])], roa.start_box.upper, rtol=1e-3)
    assert "steps" in line(text, "convergence: ")
    data = report.json_data()
    region = data["region_of_attraction"]
    assert not set(PLATOON_ONLY) & set(region), region
    assert PLATOON_WORDS.search(json.dumps(data)) is None


def test_platoon_reports_keep_their_fields():
    """A separable proof: the allowance line says one vehicle at a time and points to the joint start set;
    the JSON keeps every platoon field."""
    case = separable_case(3)
    report = verify_certificate(case.certificate)
    text = _summary(report)
    allowance = line(text, "  start allowance")
    assert "one vehicle at a time" in allowance and "not jointly" in allowance and "3 rho" in allowance
    assert "vehicles 1-3 spacing error within" in line(text, "start set: ")
    region = report.json_data()["region_of_attraction"]
    assert set(PLATOON_ONLY) <= set(region) and region["allowance_m"] is not None
    assert "one vehicle at a time" in region["claim"]
    assert math.isclose(region["convergence"]["time_s"], 0.1 * region["convergence"]["steps"])


@pytest.mark.slow
def test_linear_cli_output_has_no_platoon_words(tmp_path):
    """The whole ``verify`` output of a linear system (every line the CLI prints, not only the summary)."""
    import subprocess
    import sys

    from verifier.model.certificate_io import certificate_to_json

    path = tmp_path / "pendulum.json"
    path.write_text(certificate_to_json(pendulum()))
    out = subprocess.run([sys.executable, "-m", "verifier", "verify", str(path)], capture_output=True, text=True,
                         timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert PLATOON_WORDS.search(out.stdout) is None, out.stdout
    assert "x_1 within" in out.stdout and "convergence:" in out.stdout
