"""verification.png: what is drawn where (verifier values apart from sampled ones, verified conditions
on the floor, unavailable episodes marked), from history.csv."""

from __future__ import annotations

import warnings

import pytest

from trainer.run.history import EpisodeRecord, append_row, figure_series, plot, read_rows, unavailable_episodes


def _record(episode: int, pos: tuple, dec: tuple, verified: bool = False) -> EpisodeRecord:
    return EpisodeRecord(
        episode=episode,
        box_scale=0.5,
        start="random",
        steps=1,
        loss_v=0.0,
        loss_pi=0.0,
        dataset=0,
        pos_status=pos[0],
        pos_violation=pos[1],
        pos_bound=pos[2],
        dec_status=dec[0],
        dec_violation=dec[1],
        dec_bound=dec[2],
        verified=verified,
        verifier_s=0.0,
        train_s=0.0,
        wall_s=0.0,
    )


def _history(tmp_path):
    path = tmp_path / "history.csv"
    for rec in [
        _record(1, ("unchecked", -0.4, None), ("sampled", 3e-3, None)),  # the pre-check found a violation
        _record(2, ("verified", -13.2, 1e-6), ("violated", 2e-4, 2e-4)),
        _record(3, ("verified", None, 1e-6), ("unknown", None, 5e-2)),  # prove mode: no value for verified
        _record(4, ("unavailable", None, None), ("unavailable", None, None)),
        _record(5, ("verified", -1.0, 1e-6), ("verified", -1e-3, 1e-6), verified=True),
    ]:
        append_row(path, rec)
    return path


def test_series_keep_the_verifier_apart_from_samples_and_draw_every_verified_condition(tmp_path):
    rows = read_rows(_history(tmp_path))
    pos, dec = figure_series(rows, "pos", 1e-9), figure_series(rows, "dec", 1e-9)
    assert pos["verified"] == ([2, 3, 5], [1e-9, 1e-9, 1e-9])  # positivity on every verified episode
    assert pos["sampled"] == ([], []) and pos["verifier"] == ([], [])  # a non-violating sample is not drawn
    assert dec["sampled"] == ([1], [3e-3]) and dec["verifier"] == ([2], [2e-4])  # the sample is not the verifier's
    assert dec["bound"] == ([3], [5e-2]) and dec["verified"] == ([5], [1e-9])
    assert unavailable_episodes(rows) == [4]


@pytest.mark.slow
def test_plot_draws_without_warnings(tmp_path):
    path = _history(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plot(path, tmp_path / "verification.png")
    assert (tmp_path / "verification.png").read_bytes()[:4] == b"\x89PNG"


def test_an_unknown_without_a_bound_is_drawn_at_the_top(tmp_path):
    """Issue 21 item 9: the separable trainer's "dec unknown" episode (pair MILPs failed, no bound) was
    missing from verification.png."""
    path = tmp_path / "history.csv"
    append_row(path, _record(1, ("verified", None, 1e-6), ("unknown", None, None)))
    append_row(path, _record(2, ("verified", None, 1e-6), ("unknown", None, -0.5)))  # a bound <= 0 proves nothing
    rows = read_rows(path)
    dec = figure_series(rows, "dec", 1e-9, ceiling=3.0)
    assert dec["unknown"] == ([1, 2], [3.0, 3.0]) and dec["bound"] == ([], [])
    plot(path, tmp_path / "verification.png")
    assert (tmp_path / "verification.png").read_bytes()[:4] == b"\x89PNG"
