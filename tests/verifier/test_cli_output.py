"""What ``python -m verifier`` prints (issue 21 items 2, 3, 9; issue 24's quiet ``check``): tables whose
columns hold whatever their cells are, measured shares never rounded to 0, short errors, plain progress."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from verifier.cli.flags import PlainProgress, box_share
from verifier.cli.main import _fmt, build_parser
from verifier.cli.table import Table, format_table, split_row
from verifier.model.certificate_io import certificate_to_json
from verifier.model.known_cases import platoon_case
from verifier.results import Progress, RegionOfAttraction


def run(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "verifier", *args], capture_output=True, text=True,
                          timeout=timeout)


def columns(header: str) -> list[int]:
    """Where each column starts: after a run of two or more spaces in the title row."""
    starts = [0]
    for i in range(1, len(header)):
        if header[i] != " " and header[i - 1] == " " and header[i - 2: i] == "  ":
            starts.append(i)
    return starts


def assert_aligned(lines: list[str], ncols: int) -> list[list[str]]:
    """Every row has ``ncols`` cells, each left-aligned cell starting where its title does (the last,
    free-width column included); returns the cells."""
    starts = columns(lines[0])
    assert len(starts) == ncols, lines[0]
    rows = []
    for line in lines[1:]:
        cells = split_row(line)
        assert len(cells) == ncols, line
        for k, (cell, start) in enumerate(zip(cells, starts, strict=True)):
            if k in (0, 1, ncols - 1):  # left-aligned: the cell begins at its column
                assert line[start:].startswith(cell), (k, line)
        rows.append(cells)
    return rows


def test_table_columns_are_as_wide_as_their_widest_cell():
    rows = [("neural:a/very/long/cert.json", "11.75", "1 (run 100)"), ("linear", "0.2", "-")]
    text = format_table(("controller", "RMS jerk", "cert. N"), rows, right=(False, True, True))
    lines = text.splitlines()
    widths = [len(line) for line in lines]
    assert len(set(widths)) == 1  # right-aligned last column: every line as wide
    assert [split_row(line) for line in lines[1:]] == [["neural:a/very/long/cert.json", "11.75", "1 (run 100)"],
                                                       ["linear", "0.2", "-"]]
    table = Table.fit(("a", "b"), [], widest=(3, 0))
    assert table.line(["platoon N=100", "x"]) == "platoon N=100  x"  # an overflowing cell never merges


@pytest.mark.parametrize(("fraction", "text"), [
    (5e-05, "0.005% of the box (1 of 20000 samples)"),
    (0.0, "< 0.005% of the box (0 of 20000 samples)"),
    (0.00345, "0.34% of the box (69 of 20000 samples)"),
    (0.345, "34.5% of the box (6900 of 20000 samples)"),
])
def test_box_share_says_what_was_measured(fraction, text):
    """Issue 21 item 3: every N >= 2 region printed "0.0% of the box" where 1 of 20000 samples was in it."""
    share = box_share(RegionOfAttraction(rho=1.0, box_fraction=fraction, claim=""))
    assert share == text and "0.0%" not in share


def test_points_never_show_negative_zero():
    assert _fmt([-0.0, -0.0]) == "(0, 0)" and _fmt([-1e-9, 0.5]) == "(-1e-09, 0.5)" and _fmt(None) == "leader"


def test_plain_progress_prints_a_line_a_minute_per_condition():
    lines: list[str] = []

    class Stream:
        def write(self, text: str) -> None:
            lines.extend(t for t in text.splitlines() if t)

        def flush(self) -> None:
            pass

    show = PlainProgress(60.0, Stream())
    for t in (0.0, 30.0, 61.0, 70.0, 125.0):
        show(Progress("decrease", t, 0.25, None, 10))
    show(Progress("positivity", 61.0, None, None, 0))
    assert lines == ["  decrease: 61 s, bound 0.25  violation none  nodes 10",
                     "  decrease: 125 s, bound 0.25  violation none  nodes 10",
                     "  positivity: 61 s, bound -  violation none  nodes 0"]
    assert not any("\r" in line for line in lines)


@pytest.mark.slow
def test_check_table_aligns_long_paths_and_explains_an_unknown(tmp_path):
    """Issue 21 item 2 (rows shifted by a long cell) and issue 24 (``unknown 1800.8 -`` with no reason)."""
    deep = tmp_path / ("a-folder-whose-name-is-longer-than-the-old-fixed-width-of-forty-eight")
    deep.mkdir()
    ok = platoon_case(1, True)
    (deep / "ok.json").write_text(certificate_to_json(ok.certificate))
    # far from a proof in 0.01 s on any machine (bound about 1e3 there on a quiet 2-core one); the N = 3 case
    # with 0.05 s was proven on a fast quiet machine once, so the test failed there
    hard = platoon_case(5, True, v_copies=2, c_copies=2)
    (deep / "slow.json").write_text(certificate_to_json(hard.certificate))
    r = run("check", str(deep), "--time-limit-s", "0.01", "--split", "none", "--attack-time-s", "0")
    assert r.returncode == 3, r.stdout + r.stderr
    lines = r.stdout.splitlines()
    table = lines[: 3]
    rows = assert_aligned(table, 6)
    assert [Path(c[0]).name for c in rows] == ["ok.json", "slow.json"]
    slow = rows[1]
    assert "unknown" in slow[2:4] and "time limit reached" in slow[5]
    assert lines[3] == "NOT all verified"
    hint = next(line for line in lines if line.startswith(f"next: {deep / 'slow.json'}: "))
    assert "ran out of its 0.01 s" in hint and "--condition" in hint and hint.endswith("--time-limit-s 0.02")
    # stderr is no terminal here: the check says what it is doing
    assert f"check 1 of 2: {deep / 'ok.json'} (platoon N=1)" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.slow
def test_verify_of_a_directory_points_to_check(tmp_path):
    r = run("verify", str(tmp_path))
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert f"python -m verifier check {tmp_path}" in r.stderr


@pytest.mark.slow
def test_schema_into_a_closed_pipe_says_nothing():
    """``python -m verifier schema | head`` ended with ``error: internal error (BrokenPipeError)``."""
    read, write = os.pipe()
    os.close(read)  # the reader is gone before the first write: a broken pipe, deterministically
    try:
        r = subprocess.run([sys.executable, "-m", "verifier", "schema"], stdout=write, stderr=subprocess.PIPE,
                           text=True, timeout=60)
    finally:
        os.close(write)
    assert r.returncode == 141 and r.stderr == ""


def test_check_help_names_paths_and_gives_one_default_each():
    sub = next(a for a in build_parser()._actions if a.dest == "command").choices["check"]
    text = sub.format_help()
    paths = next(a for a in sub._actions if a.dest == "paths")
    assert paths.help and "*.json" in paths.help
    for action in sub._actions:
        if action.help:
            assert action.help.count("(default") <= 1, action.help
    assert "(default: True)" not in text and "(default: False)" not in text


def test_the_summary_states_the_measured_share():
    from verifier.cli.main import _summary
    from verifier.results import VerificationReport

    roa = RegionOfAttraction(rho=0.0113, box_fraction=5e-05, claim="")
    text = _summary(VerificationReport(verified=True, conditions={}, region_of_attraction=roa))
    assert "region of attraction: V(x) <= 0.0113, 0.005% of the box (1 of 20000 samples)" in text
    assert "0.0%" not in text
