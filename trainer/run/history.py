"""``history.csv`` (one row per episode) and ``verification.png`` (the paper's per-episode violations).

matplotlib is imported by ``plot`` only: the trainer's CLI and ``--help`` do not need it.
"""

from __future__ import annotations

import csv
import logging
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

FIGURE_FILE = "verification.png"


@dataclass
class EpisodeRecord:
    """One episode.  ``*_status``: verified / violated / unknown from the verifier, ``sampled`` when the
    sampled pre-check found a (real, float64) violation and no MILP was run, ``unavailable`` when the
    verifier gave no answer, ``skipped`` with --no-verify.  Violations in the units of V; times in s."""

    episode: int
    box_scale: float
    start: str
    steps: int
    loss_v: float
    loss_pi: float
    dataset: int
    pos_status: str
    pos_violation: float | None
    pos_bound: float | None
    dec_status: str
    dec_violation: float | None
    dec_bound: float | None
    verified: bool
    verifier_s: float
    train_s: float
    wall_s: float
    note: str = ""


COLUMNS = [f.name for f in fields(EpisodeRecord)]


def append_row(path: Path, record: EpisodeRecord) -> None:
    """Append one row (writing the header first if the file is new)."""
    new = not path.exists()
    with path.open("a", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=COLUMNS)
        if new:
            writer.writeheader()
        writer.writerow({k: ("" if v is None else v) for k, v in asdict(record).items()})


def read_rows(path: Path) -> list[dict[str, str]]:
    if not path.exists():
        return []
    with path.open(newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def truncate(path: Path, episodes: int) -> None:
    """Keep the rows of the first ``episodes`` episodes (a resumed run rewrites any later ones)."""
    rows = [r for r in read_rows(path) if int(r["episode"]) <= episodes]
    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)


CONDITION_STYLE = {"pos": ("positivity (eq. 7a)", "tab:blue", "o"), "dec": ("decrease (eq. 7b)", "tab:orange", "s")}


def _value(text: str | None) -> float | None:
    return None if text in ("", None) else float(text)


def _floor(rows: list[dict[str, str]]) -> float:
    """The log axis' floor, where conditions the verifier proved are drawn: a decade below the smallest
    positive value shown (1e-8 when there is none)."""
    shown = [
        v
        for r in rows
        for key in ("pos", "dec")
        for v in (_value(r[f"{key}_violation"]), _value(r[f"{key}_bound"]))
        if v is not None and v > 0
    ]
    return 10.0 ** (np.floor(np.log10(min(shown))) - 1) if shown else 1e-8


def _floor_top(rows: list[dict[str, str]]) -> float:
    """The largest value drawn (0 when none)."""
    values = [_value(r[f"{key}_{col}"]) for r in rows for key in ("pos", "dec") for col in ("violation", "bound")]
    return max([v for v in values if v is not None] + [0.0])


Series = dict[str, tuple[list[int], list[float]]]


def figure_series(rows: list[dict[str, str]], key: str, floor: float, ceiling: float = 1.0) -> Series:
    """What the figure draws for condition ``key`` (``pos`` or ``dec``): category -> (episodes, values).

    ``verifier``: the verifier's float64-checked worst violation of a ``violated`` answer; ``bound``: an
    ``unknown`` answer's proven upper bound (when positive); ``unknown``: an ``unknown`` answer without a
    positive bound (the separable trainer's failed pair MILPs), drawn at ``ceiling`` (the top of the
    figure: nothing bounds it); ``sampled``: a sampled violation (pre-check, or ``--no-verify``), never the
    verifier's; ``verified``: proven by the verifier, drawn at ``floor``.
    """
    out: Series = {name: ([], []) for name in ("verifier", "bound", "unknown", "sampled", "verified")}
    for r in rows:
        status, e = r[f"{key}_status"], int(r["episode"])
        value, bound = _value(r[f"{key}_violation"]), _value(r[f"{key}_bound"])
        if status == "violated" and value is not None and value > 0:
            where = ("verifier", value)
        elif status == "unknown" and bound is not None and bound > 0:
            where = ("bound", bound)
        elif status == "unknown":
            where = ("unknown", ceiling)
        elif status in ("sampled", "skipped") and value is not None and value > 0:
            where = ("sampled", value)
        elif status == "verified":
            where = ("verified", floor)
        else:
            continue
        out[where[0]][0].append(e)
        out[where[0]][1].append(where[1])
    return out


def unavailable_episodes(rows: list[dict[str, str]]) -> list[int]:
    """Episodes in which the verifier gave no answer."""
    return [int(r["episode"]) for r in rows if "unavailable" in (r["pos_status"], r["dec_status"])]


def plot(history_csv: Path, out_png: Path) -> None:
    """The paper's per-episode figure from ``history.csv``: worst violations on a log axis, box scale below.

    Per condition (colour and marker; ``figure_series``): the verifier's worst violation (filled), an
    ``unknown`` answer's proven upper bound (cross; without a bound, a hollow diamond at the top), a
    sampled violation (hollow: a real violation found without a MILP, not the verifier's worst), and
    conditions the verifier proved (on the floor line, the two conditions side by side).  Green lines:
    episodes where both conditions were verified on that box; grey bands: episodes where the verifier
    gave no answer.  Unchecked conditions are not drawn.
    """
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    from matplotlib.ticker import MaxNLocator

    rows = read_rows(history_csv)
    if not rows:
        return
    ep = np.array([int(r["episode"]) for r in rows])
    floor = _floor(rows)
    fig = Figure(figsize=(7.5, 5.0), layout="constrained")
    ax, ax_box = fig.subplots(2, 1, sharex=True, height_ratios=[3, 1])
    present: set[str] = set()
    top = 30.0 * max(_floor_top(rows), floor)
    for shift, (key, (_, colour, marker)) in zip((-0.12, 0.12), CONDITION_STYLE.items(), strict=True):
        series = figure_series(rows, key, floor, ceiling=top / 3.0)
        present |= {name for name, (e, _) in series.items() if e}
        ax.plot(*series["verifier"], marker, color=colour, ms=5, ls="none")
        ax.plot(*series["bound"], "x", color=colour, ms=6, ls="none")
        e, v = series["unknown"]
        ax.plot(np.asarray(e, dtype=float) + shift, v, "d", color=colour, mfc="none", ms=6, ls="none")
        ax.plot(*series["sampled"], marker, color=colour, mfc="none", ms=5, ls="none")
        e, v = series["verified"]
        ax.plot(np.asarray(e, dtype=float) + shift, v, marker, color=colour, ms=4.5, ls="none")
    ax.axhline(floor, color="0.6", lw=0.8, ls="--")
    for r, e in zip(rows, ep, strict=True):
        if r["verified"] == "True":
            for a in (ax, ax_box):
                a.axvline(e, color="tab:green", alpha=0.35, lw=1.5)
    for e in unavailable_episodes(rows):
        present.add("unavailable")
        for a in (ax, ax_box):
            a.axvspan(e - 0.5, e + 0.5, color="0.5", alpha=0.3, lw=0)
    ax.set_ylim(floor / 3.0, top)
    ax.set_yscale("log")
    ax.set_ylabel("max violation (units of V)")
    ax.set_title("Worst violation per episode", fontsize=11)
    ax.text(ep[0] - 0.5, floor * 1.3, "verified (max violation \u2264 tolerance)", fontsize=7, color="0.4")
    scales = [float(r["box_scale"]) for r in rows]
    ax_box.step(ep, scales, "k-", where="mid", lw=1.2)
    ax_box.plot(ep, scales, "k.", ms=4)
    ax_box.set_ylim(0, 1.08)
    ax_box.set_ylabel("box scale")
    ax_box.set_xlabel("episode")
    if len(ep) <= 15:
        ax_box.set_xticks(ep)
    else:
        ax_box.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax_box.set_xlim(ep[0] - 0.6, ep[-1] + 0.6)
    handles = [Line2D([], [], color=c, marker=m, ls="none", label=label) for label, c, m in CONDITION_STYLE.values()]
    handles += [
        Line2D([], [], color="k", marker="o", ls="none", label="verifier's worst violation"),
        Line2D([], [], color="tab:green", alpha=0.6, lw=1.5, label="both verified on that box"),
    ]
    optional = {
        "sampled": Line2D([], [], color="k", marker="o", mfc="none", ls="none", label="sampled pre-check (no MILP)"),
        "bound": Line2D([], [], color="k", marker="x", ls="none", label="unknown: proven upper bound"),
        "unknown": Line2D([], [], color="k", marker="d", mfc="none", ls="none", label="unknown, no bound"),
        "unavailable": Patch(color="0.5", alpha=0.3, label="verifier unavailable"),
    }
    handles += [h for key, h in optional.items() if key in present]
    fig.legend(handles=handles, loc="outside lower center", ncol=4, fontsize=7, frameon=False)
    fig.savefig(out_png, dpi=150)


def draw_figure(history_csv: Path, out_dir: Path) -> None:
    """``out_dir/verification.png`` from ``history_csv``; a failure is logged, never raised (the figure is
    a convenience: a run is never lost over it)."""
    try:
        plot(history_csv, out_dir / FIGURE_FILE)
    except Exception:
        log.exception("could not draw %s", FIGURE_FILE)
