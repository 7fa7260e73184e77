"""``history.csv`` (one row per episode) and ``verification.png`` (the paper's per-episode violations)."""

from __future__ import annotations

import csv
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from matplotlib.figure import Figure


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


def plot(history_csv: Path, out_png: Path) -> None:
    """Per-episode worst violations (positivity, decrease; clipped at 1e-8 for the log axis) and box scale."""
    rows = read_rows(history_csv)
    if not rows:
        return
    ep = [int(r["episode"]) for r in rows]

    def series(key: str) -> list[float]:
        return [max(float(r[key]), 1e-8) if r[key] not in ("", None) else float("nan") for r in rows]

    fig = Figure(figsize=(7, 3.5))
    ax = fig.subplots()
    ax.semilogy(ep, series("pos_violation"), "o-", ms=3, label="positivity (eq. 7a)")
    ax.semilogy(ep, series("dec_violation"), "s-", ms=3, label="decrease (eq. 7b)")
    for e, r in zip(ep, rows, strict=True):
        if r["verified"] == "True":
            ax.axvline(e, color="g", alpha=0.25)
    ax.set_xlabel("episode")
    ax.set_ylabel("max violation (clipped at 1e-8)")
    ax2 = ax.twinx()
    ax2.step(ep, [float(r["box_scale"]) for r in rows], "k:", where="post", label="box scale")
    ax2.set_ylabel("box scale")
    ax2.set_ylim(0, 1.05)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title("verifier's worst violations per episode (green: verified on that box)")
    fig.tight_layout()
    fig.savefig(out_png, dpi=120)
